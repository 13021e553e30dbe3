# dmpd for arm 1 of cell 1 with mutual TLS: a peer connected to the cell's router
# (config/cell/router-tls.json5) with its certificate (config/cell/make-certs.sh DIR arm1). Copy to
# /etc/dmpd/dmpd.yaml on arm 1's robot PC, then edit the router's and the controller's addresses. Arm 2: the
# same with arm2 (prefix, certificate). Every key not given here has its default (config/dmpd.yaml).
zenoh:
  # every key of this arm: cell1/arm1/dmp/goal, cell1/arm1/dmp/play, ...
  prefix: cell1/arm1/dmp
  # loopback: only the generator connects here; the rest of the cell comes through the router
  listen: ['tcp/127.0.0.1:7447']
  # the cell's router, over TLS (the router's certificate must list this address in its SAN)
  connect: ['tls/192.168.10.1:7447']
  tls_root_ca: /etc/dmpd/pki/ca.pem
  # CN=arm1: the name the router's access control knows this daemon by
  tls_certificate: /etc/dmpd/pki/arm1.pem
  # the private key, handed to the service by the drop-in config/cell/dmpd-cell.conf (LoadCredential)
  tls_private_key: /run/credentials/dmpd.service/arm.key
robot:
  backend: melfa
  host: 192.168.10.11
  port: 10000
