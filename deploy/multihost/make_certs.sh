#!/usr/bin/env bash
# Everything a multi-host run's hosts need to log in to its router (deploy/multihost/README.md):
#   deploy/multihost/make_certs.sh ROUTER_HOST [OUT_DIR]     (OUT_DIR: deploy/multihost/certs)
# ROUTER_HOST is the name or IP the other hosts use to reach the router (it goes into the
# router certificate's subjectAltName). Writes into OUT_DIR:
#   ca.pem, ca-key.pem                 a private CA (move ca-key.pem off the router host:
#                                      whoever holds it can mint certificates)
#   router.pem, router-key.pem         the router's certificate (TLS server)
#   ROLE.pem, ROLE-key.pem             a client certificate per role (learner, teacher, actor):
#                                      the router takes no client without one of this CA's (mTLS)
#   credentials.txt                    the router's users, a random password per role
#   ROLE.json5                         each role's --zenoh-config: this CA, its certificate and key,
#                                      its user and password (client.json5 filled in)
# Keys, credentials.txt and the ROLE.json5 files are 0600, the directory 0700. A host of a role
# needs ca.pem, ROLE.pem, ROLE-key.pem and ROLE.json5 at the same paths (OUT_DIR as given).
set -euo pipefail
host=${1:?usage: make_certs.sh ROUTER_HOST [OUT_DIR]}
here=$(dirname "${BASH_SOURCE[0]}")
out=${2:-$here/certs}
if [ -e "$out/ca.pem" ]; then
  # A new CA would stop every host's copy of ca.pem from matching.
  echo "make_certs.sh: $out/ca.pem exists; remove $out first to make a new CA" >&2
  exit 1
fi
umask 077
mkdir -p "$out"
chmod 700 "$out"
# An IP address (v4, or v6 with a colon) is an IP SAN; anything else a DNS name.
if [[ $host =~ ^[0-9.]+$ || $host == *:* ]]; then san="IP:$host"; else san="DNS:$host"; fi
openssl req -x509 -newkey rsa:2048 -nodes -days 825 -subj "/CN=reed-ca" \
  -keyout "$out/ca-key.pem" -out "$out/ca.pem" 2>/dev/null
# sign NAME CN EXTENSIONS: NAME.pem and NAME-key.pem, signed by the CA.
sign() {
  openssl req -newkey rsa:2048 -nodes -subj "/CN=$2" -keyout "$out/$1-key.pem" -out "$out/$1.csr" 2>/dev/null
  openssl x509 -req -in "$out/$1.csr" -CA "$out/ca.pem" -CAkey "$out/ca-key.pem" -CAcreateserial -days 825 \
    -extfile <(printf "basicConstraints=CA:FALSE\nkeyUsage=digitalSignature,keyEncipherment\n%s" "$3") \
    -out "$out/$1.pem" 2>/dev/null
  rm -f "$out/$1.csr"
}
sign router "$host" "subjectAltName=$san
extendedKeyUsage=serverAuth"
for role in learner teacher actor; do
  sign "$role" "reed-$role" "extendedKeyUsage=clientAuth"
done
rm -f "$out/ca.srl"
# Certificates are public; keys stay 0600.
chmod 644 "$out/ca.pem" "$out/router.pem" "$out/learner.pem" "$out/teacher.pem" "$out/actor.pem"

for role in learner teacher actor; do
  printf '%s:%s\n' "$role" "$(openssl rand -hex 16)"
done >"$out/credentials.txt"
for role in learner teacher actor; do
  password=$(sed -n "s/^$role://p" "$out/credentials.txt")
  sed -e "s|deploy/multihost/certs/ca.pem|$out/ca.pem|" \
    -e "s|deploy/multihost/certs/actor.pem|$out/$role.pem|" \
    -e "s|deploy/multihost/certs/actor-key.pem|$out/$role-key.pem|" \
    -e "s|user: \"actor\"|user: \"$role\"|" \
    -e "s|\"change-me\"|\"$password\"|" \
    "$here/client.json5" >"$out/$role.json5"
  grep -q "\"$password\"" "$out/$role.json5" || { echo "make_certs.sh: client.json5 did not take the password" >&2; exit 1; }
done
echo "certificates, credentials and role configs for router $host in $out"
