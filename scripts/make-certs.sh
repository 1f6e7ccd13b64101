#!/usr/bin/env bash
# Makes what `cathplan serve` needs beyond loopback, with Debian's openssl: a CA, a server
# certificate for the given names, a client certificate (mutual TLS), and tokens.
#
#   bash scripts/make-certs.sh DIR [--san IP:127.0.0.1,DNS:localhost] [--days 365] [--test]
#
# DIR receives (keys and tokens mode 0600):
#   ca.pem ca.key              the CA (give ca.pem to the clients: --tls-ca; to the server:
#                              --tls-client-ca for mutual TLS)
#   server.pem server.key      the server's certificate for --san (--tls-cert, --tls-key)
#   client.pem client.key      a client certificate signed by the CA (--tls-cert, --tls-key)
#   tokens                     the server's --token-file: "admin admin TOKEN", "query query TOKEN"
#   admin.token query.token    the clients' --token-file (the token alone)
# With --test, also what the tests refuse or reload to (CA valid 2 days):
#   other-ca.pem other-client.pem/.key   a CA that did not sign the server, and its client
#   expired-client.pem/.key              signed by the CA, valid 1-2 Jan 2020 only
#   dated-client.pem/.key                made as the expired one, but valid now (its control)
#   server2.pem server2.key              a second server certificate (subject CN=cathplan-server-2)
# Elliptic-curve keys (P-256): quick to make, and what gRPC's TLS prefers.
set -euo pipefail
DIR=""
SAN="IP:127.0.0.1,DNS:localhost"
DAYS=365
TEST=0
while [ $# -gt 0 ]; do
  case "$1" in
    --san) SAN="$2"; shift 2 ;;
    --days) DAYS="$2"; shift 2 ;;
    --test) TEST=1; DAYS=2; shift ;;
    -*) echo "make-certs: unknown flag $1" >&2; exit 2 ;;
    *) DIR="$1"; shift ;;
  esac
done
if [ -z "$DIR" ]; then
  echo "usage: make-certs.sh DIR [--san IP:...,DNS:...] [--days N] [--test]" >&2
  exit 2
fi
command -v openssl >/dev/null || { echo "make-certs: openssl not found (Debian: openssl; scripts/setup.sh)" >&2; exit 2; }
mkdir -p "$DIR"
cd "$DIR"
umask 077

key() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; }
ca() {  # ca NAME SUBJECT
  key "$1.key"
  openssl req -x509 -new -key "$1.key" -out "$1.pem" -days "$DAYS" -subj "$2" 2>/dev/null
}
leaf() {  # leaf NAME SUBJECT CA EXTENSIONS
  key "$1.key"
  openssl req -new -key "$1.key" -out "$1.csr" -subj "$2" 2>/dev/null
  printf '%s\n' "$4" > "$1.ext"
  openssl x509 -req -in "$1.csr" -CA "$3.pem" -CAkey "$3.key" -CAcreateserial -days "$DAYS" -sha256 \
    -extfile "$1.ext" -out "$1.pem" 2>/dev/null
  rm -f "$1.csr" "$1.ext"
}
SERVER_EXT="subjectAltName=$SAN
extendedKeyUsage=serverAuth"
CLIENT_EXT="extendedKeyUsage=clientAuth"

ca ca "/CN=cathplan-ca"
leaf server "/CN=cathplan-server" ca "$SERVER_EXT"
leaf client "/CN=cathplan-client" ca "$CLIENT_EXT"
ADMIN="$(openssl rand -hex 24)"
QUERY="$(openssl rand -hex 24)"
printf '# NAME ROLE TOKEN (cathplan serve --token-file)\nadmin admin %s\nquery query %s\n' "$ADMIN" "$QUERY" > tokens
printf '%s\n' "$ADMIN" > admin.token
printf '%s\n' "$QUERY" > query.token

if [ $TEST -eq 1 ]; then
  ca other-ca "/CN=cathplan-other-ca"
  leaf other-client "/CN=cathplan-other-client" other-ca "$CLIENT_EXT"
  leaf server2 "/CN=cathplan-server-2" ca "$SERVER_EXT"
  # An expired certificate needs explicit dates: `openssl ca` with a throwaway database.
  key expired-client.key
  openssl req -new -key expired-client.key -out expired-client.csr -subj "/CN=cathplan-expired-client" 2>/dev/null
  mkdir -p ca-db && : > ca-db/index.txt && echo 01 > ca-db/serial
  cat > ca-db/ca.cnf <<'CNF'
[ca]
default_ca = c
[c]
database = ca-db/index.txt
new_certs_dir = ca-db
serial = ca-db/serial
default_md = sha256
policy = p
unique_subject = no
[p]
commonName = supplied
CNF
  openssl ca -batch -config ca-db/ca.cnf -cert ca.pem -keyfile ca.key -in expired-client.csr \
    -out expired-client.pem -startdate 20200101000000Z -enddate 20200102000000Z -notext 2>/dev/null
  key dated-client.key
  openssl req -new -key dated-client.key -out dated-client.csr -subj "/CN=cathplan-dated-client" 2>/dev/null
  openssl ca -batch -config ca-db/ca.cnf -cert ca.pem -keyfile ca.key -in dated-client.csr \
    -out dated-client.pem -days "$DAYS" -notext 2>/dev/null
  rm -rf ca-db expired-client.csr dated-client.csr
fi
chmod 644 ./*.pem
echo "make-certs: wrote $(ls | tr '\n' ' ')in $DIR" >&2
