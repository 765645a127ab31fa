# The Zenoh router of docker-compose.yml where eclipse/zenoh cannot be pulled: the refcart image running
# `python -m session.zenohd` (zenohd's flags, the eclipse-zenoh release of constraints.txt).  Built by
# scripts/compose.sh (`make compose-up`) as refcart-zenohd:latest; see docs/deploy-compose.md.
ARG REFCART_IMAGE=refcart:latest
FROM ${REFCART_IMAGE}
USER root
# the compose health check is zenohd's: `wget` of the REST path (the debootstrapped base has wget)
RUN command -v wget >/dev/null || (apt-get update -qq && apt-get install -y -qq --no-install-recommends wget \
    && rm -rf /var/lib/apt/lists/*)
USER refcart
WORKDIR /data
ENTRYPOINT ["python", "-m", "session.zenohd"]
CMD ["--listen", "tcp/0.0.0.0:7447", "--rest-http-port", "127.0.0.1:8000"]
