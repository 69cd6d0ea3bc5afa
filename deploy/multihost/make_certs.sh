#!/usr/bin/env bash
# A private CA and a certificate for the router host, for zenoh's TLS links.
#   deploy/multihost/make_certs.sh ROUTER_HOST [OUT_DIR]
# ROUTER_HOST is the name or IP the other hosts use to reach the router (it goes into the
# certificate's subjectAltName). Writes OUT_DIR/{ca.pem, ca-key.pem, router.pem, router-key.pem};
# copy ca.pem to every host and keep router-key.pem on the router host; move ca-key.pem off
# it (whoever holds it can mint certificates) — it is needed only to make new ones.
set -euo pipefail
host=${1:?usage: make_certs.sh ROUTER_HOST [OUT_DIR]}
out=${2:-$(dirname "${BASH_SOURCE[0]}")/certs}
if [ -e "$out/ca.pem" ]; then
  # A new CA would stop every host's copy of ca.pem from matching.
  echo "make_certs.sh: $out/ca.pem exists; remove $out first to make a new CA" >&2
  exit 1
fi
mkdir -p "$out"
# An IP address (v4, or v6 with a colon) is an IP SAN; anything else a DNS name.
if [[ $host =~ ^[0-9.]+$ || $host == *:* ]]; then san="IP:$host"; else san="DNS:$host"; fi
openssl req -x509 -newkey rsa:2048 -nodes -days 825 -subj "/CN=reed-ca" \
  -keyout "$out/ca-key.pem" -out "$out/ca.pem" 2>/dev/null
openssl req -newkey rsa:2048 -nodes -subj "/CN=$host" \
  -keyout "$out/router-key.pem" -out "$out/router.csr" 2>/dev/null
openssl x509 -req -in "$out/router.csr" -CA "$out/ca.pem" -CAkey "$out/ca-key.pem" -CAcreateserial \
  -days 825 -extfile <(printf "subjectAltName=%s\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth" "$san") \
  -out "$out/router.pem" 2>/dev/null
rm -f "$out/router.csr" "$out/ca.srl"
echo "certificates for $host in $out"
