# refcart: one image for the service, the tracker and the simulated carts (see docker-compose.yml).
#   docker build -t refcart .
#   docker run --rm refcart --help
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /opt/refcart
# dependencies first (pinned by constraints.txt), so a code change does not reinstall them
COPY pyproject.toml constraints.txt README.md ./
# REFCART_EXTRAS: optional dependency groups too, comma-separated (docker-compose's ros2-adapter: "ros2")
ARG REFCART_EXTRAS=""
RUN python -c "import os, tomllib; p = tomllib.load(open('pyproject.toml', 'rb'))['project']; print(chr(10).join(p['dependencies'] + [d for e in os.environ['REFCART_EXTRAS'].split(',') if e for d in p['optional-dependencies'][e]]))" \
        > /tmp/requirements.txt \
    && pip install -c constraints.txt -r /tmp/requirements.txt

COPY control control
COPY planner planner
COPY traffic traffic
COPY offline offline
COPY wire wire
COPY session session
COPY process process
COPY tracker tracker
COPY robots robots
COPY service service
COPY clients clients
COPY refcart refcart
COPY examples examples
RUN pip install --no-deps . \
    && useradd --system --create-home --uid 10001 refcart \
    && mkdir -p /data && chown refcart /data

USER refcart
WORKDIR /data
EXPOSE 8000
ENTRYPOINT ["refcart"]
CMD ["serve", "--host", "0.0.0.0", "--port", "8000", "--db", "/data/refcart.sqlite3"]
