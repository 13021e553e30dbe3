# dmpd for arm 1 of cell 1: a peer connected to the cell's router (config/cell/router.json5), serving its
# arm under its own prefix. Copy to /etc/dmpd/dmpd.yaml on arm 1's robot PC, then edit the router's and the
# controller's addresses. Every key not given here has its default (config/dmpd.yaml documents them all).
zenoh:
  # every key of this arm: cell1/arm1/dmp/goal, cell1/arm1/dmp/play, ...
  prefix: cell1/arm1/dmp
  # loopback: only the generator connects here; the rest of the cell comes through the router
  listen: ['tcp/127.0.0.1:7447']
  # the cell's router
  connect: ['tcp/192.168.10.1:7447']
  # this daemon's user at the router; the users file holds its line arm1:<password>, the same line as in the
  # router's users file (example: config/cell/arm1-users.example.txt; install it with mode 0600)
  user: arm1
  users_file: /etc/dmpd/arm1-users.txt
robot:
  backend: melfa
  host: 192.168.10.11
  port: 10000
