#!/bin/sh
# Certificates for mutual TLS in a cell: one CA, then one key and certificate per name (the router, each
# arm, each person). The certificate's common name (CN) is the name the router's access control matches
# (config/cell/router-tls.json5, cert_common_names).
#
#   config/cell/make-certs.sh DIR NAME...         e.g.  make-certs.sh /etc/dmpd/pki router arm1 arm2 operator
#   SAN=DNS:router.cell1,IP:192.168.10.1 config/cell/make-certs.sh DIR router
#
# SAN: the addresses the certificate is valid for (default DNS:localhost,IP:127.0.0.1). A client checks the
# router's certificate against the address it connects to, so the router's SAN must list that address.
# The CA key (DIR/ca.key) signs every certificate: keep it off the network; it is made once and reused.
# Private keys are written with mode 0600. Needs openssl (1.1.1 or later).
set -eu
[ $# -ge 2 ] || { sed -n '2,13p' "$0"; exit 2; }
dir=$1; shift
san=${SAN:-DNS:localhost,IP:127.0.0.1}
days=${DAYS:-825}
mkdir -p "$dir"
umask 077
if [ ! -f "$dir/ca.key" ]; then
  openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -days "$days" \
    -subj "/CN=dmpd cell CA" -keyout "$dir/ca.key" -out "$dir/ca.pem" 2>/dev/null
fi
ext=$(mktemp)
trap 'rm -f "$ext"' EXIT
printf 'subjectAltName=%s\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n' \
  "$san" > "$ext"
for name in "$@"; do
  openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -subj "/CN=$name" \
    -keyout "$dir/$name.key" -out "$dir/$name.csr" 2>/dev/null
  openssl x509 -req -in "$dir/$name.csr" -CA "$dir/ca.pem" -CAkey "$dir/ca.key" -CAcreateserial \
    -days "$days" -extfile "$ext" -out "$dir/$name.pem" 2>/dev/null
  rm -f "$dir/$name.csr"
  chmod 0644 "$dir/$name.pem"
  echo "$dir/$name.pem $dir/$name.key (CN=$name)"
done
chmod 0644 "$dir/ca.pem"
