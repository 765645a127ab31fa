#!/bin/sh
# Make a throw-away CA and a router certificate (for localhost/127.0.0.1 and the names given) in ./certs.
# Test and example use only: production certificates come from your own PKI.
# Usage: sh examples/zenoh/make-test-certs.sh [DIR] [DNS-NAME ...]
set -eu
dir=${1:-certs}; [ $# -gt 0 ] && shift
mkdir -p "$dir"
san="DNS:localhost,IP:127.0.0.1"
for n in "$@"; do san="$san,DNS:$n"; done
openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -days 30 \
  -subj "/CN=refcart-test-ca" -keyout "$dir/ca.key" -out "$dir/ca.pem" 2>/dev/null
openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -subj "/CN=refcart-router" \
  -keyout "$dir/router.key" -out "$dir/router.csr" 2>/dev/null
printf 'subjectAltName=%s\nbasicConstraints=CA:FALSE\nextendedKeyUsage=serverAuth,clientAuth\n' "$san" \
  > "$dir/router.ext"
openssl x509 -req -in "$dir/router.csr" -CA "$dir/ca.pem" -CAkey "$dir/ca.key" -CAcreateserial -days 30 \
  -extfile "$dir/router.ext" -out "$dir/router.pem" 2>/dev/null
rm -f "$dir/router.csr" "$dir/router.ext" "$dir/ca.srl"
echo "wrote $dir/ca.pem $dir/router.pem $dir/router.key (and the CA key $dir/ca.key)"
