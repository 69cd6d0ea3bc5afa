#!/usr/bin/env bash
# Everything a multi-host run's hosts need to log in to its router (deploy/multihost/README.md):
#   deploy/multihost/make_certs.sh ROUTER_HOST [OUT_DIR] [--actors ID,ID...]
# (OUT_DIR: deploy/multihost/certs; actors: a0). ROUTER_HOST is the name or IP the other hosts
# use to reach the router (it goes into the router certificate's subjectAltName). Each actor
# id is an identity of its own: its certificate, user and config, and rules in the router's
# access control that let it publish only as itself (docs/trust.md). Writes into OUT_DIR:
#   ca.pem, ca-key.pem                 a private CA (move ca-key.pem off the router host:
#                                      whoever holds it can mint certificates)
#   router.pem, router-key.pem         the router's certificate (TLS server)
#   NAME.pem, NAME-key.pem             a client certificate for the learner, the teacher and each
#                                      actor (NAME actor-ID, CN reed-actor-ID): the router takes no
#                                      client without one of this CA's (mTLS)
#   credentials.txt                    the router's users, a random password each
#   NAME.json5                         each one's --zenoh-config: this CA, its certificate and key,
#                                      its user and password (client.json5 filled in)
#   router.json5                       the router's config (router.json5 filled in: these files,
#                                      and each actor's rules)
# Keys, credentials.txt and the json5 files are 0600, the directory 0700. A host needs
# ca.pem, NAME.pem, NAME-key.pem and NAME.json5 at the same paths (OUT_DIR as given).
set -euo pipefail
usage="usage: make_certs.sh ROUTER_HOST [OUT_DIR] [--actors ID,ID...]"
host=${1:?$usage}
shift
here=$(dirname "${BASH_SOURCE[0]}")
out=$here/certs
actors=a0
while [ $# -gt 0 ]; do
  case $1 in
    --actors) actors=${2:?$usage}; shift 2 ;;
    --actors=*) actors=${1#--actors=}; shift ;;
    -*) echo "make_certs.sh: unknown option $1; $usage" >&2; exit 2 ;;
    *) out=$1; shift ;;
  esac
done
IFS=, read -r -a actor_ids <<<"$actors"
for id in "${actor_ids[@]}"; do
  # An actor id is a key segment (reed's RunKeys): no wildcard, no separator.
  [[ $id =~ ^[A-Za-z0-9_-]{1,64}$ ]] || { echo "make_certs.sh: actor id '$id' must be 1-64 of [A-Za-z0-9_-]" >&2; exit 2; }
done
names=(learner teacher)
for id in "${actor_ids[@]}"; do names+=("actor-$id"); done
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
for name in "${names[@]}"; do
  sign "$name" "reed-$name" "extendedKeyUsage=clientAuth"
done
rm -f "$out/ca.srl"
# Certificates are public; keys stay 0600.
chmod 644 "$out/ca.pem" "$out/router.pem"
for name in "${names[@]}"; do chmod 644 "$out/$name.pem"; done

for name in "${names[@]}"; do
  printf '%s:%s\n' "$name" "$(openssl rand -hex 16)"
done >"$out/credentials.txt"
for name in "${names[@]}"; do
  password=$(sed -n "s/^$name://p" "$out/credentials.txt")
  sed -e "s|deploy/multihost/certs/ca.pem|$out/ca.pem|" \
    -e "s|deploy/multihost/certs/actor-a0.pem|$out/$name.pem|" \
    -e "s|deploy/multihost/certs/actor-a0-key.pem|$out/$name-key.pem|" \
    -e "s|user: \"actor-a0\"|user: \"$name\"|" \
    -e "s|\"change-me\"|\"$password\"|" \
    "$here/client.json5" >"$out/$name.json5"
  grep -q "\"$password\"" "$out/$name.json5" || { echo "make_certs.sh: client.json5 did not take the password" >&2; exit 1; }
done

# The router's config: this directory's files, and for each actor its own rules — it may put
# only on its own keys, and read only what is its own or every actor's (docs/trust.md).
rules="" subjects="" policies=""
for id in "${actor_ids[@]}"; do
  a="actor-$id"
  rules+="      { id: \"$a-puts\", messages: [\"put\"], flows: [\"ingress\"], permission: \"allow\",
        key_exprs: [\"reed/*/transitions/$id\", \"reed/*/join/$id\", \"reed/*/eval/result/$id\"] },
      { id: \"$a-alive\", messages: [\"liveliness_token\"], flows: [\"ingress\"], permission: \"allow\",
        key_exprs: [\"reed/*/alive/actor/$id\"] },
      { id: \"$a-reads\", messages: [\"declare_subscriber\", \"query\"], flows: [\"ingress\"], permission: \"allow\",
        key_exprs: [\"reed/*/policy\", \"reed/*/run\", \"reed/*/pace/$id\", \"reed/*/eval/request/$id\"] },
"
  subjects+="      { id: \"$a\", usernames: [\"$a\"], cert_common_names: [\"reed-$a\"] },
"
  policies+="      { rules: [\"$a-puts\", \"$a-alive\", \"$a-reads\", \"watch-the-learner\"], subjects: [\"$a\"] },
"
done
while IFS= read -r line; do
  case $line in
    *"make_certs.sh: each actor's rules"*) printf '%s' "$rules" ;;
    *"make_certs.sh: each actor's subject"*) printf '%s' "$subjects" ;;
    *"make_certs.sh: each actor's policy"*) printf '%s' "$policies" ;;
    *) printf '%s\n' "${line//deploy\/multihost\/certs/$out}" ;;
  esac
done <"$here/router.json5" >"$out/router.json5"
grep -q "reed-actor-${actor_ids[0]}" "$out/router.json5" || { echo "make_certs.sh: router.json5 took no actor" >&2; exit 1; }
echo "certificates, credentials and configs for router $host and actors ${actors} in $out"
