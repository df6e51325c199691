# compose.yaml - btserver replicas behind HAProxy, and one panel instance.
#
#   docker compose -f docker/compose.yaml up --build --scale btserver=4
#   btclient --host localhost:7878 --size 3840x2160 -o big.png   # any replica, via HAProxy
#   btclient --host localhost:7879 --watch -o live.png           # the panel instance
#
# btserver   the replicas.  No host ports: clients reach them only through
#            HAProxy, which finds them by this service's name in Docker's DNS
#            (docker/haproxy.cfg, up to 8).  Their Modbus door is off.
# btpanel    the one designated instance with Modbus.  Modbus state (the
#            current scene, the last frame, the "render now" coil) is per
#            server, so a panel must talk to one server, and so must the
#            clients that follow what the panel does (--current, --watch,
#            scene get/set): that is this instance, on host port 7879.  It is
#            not in HAProxy's pool.
# haproxy    TCP balancing (leastconn) with a PING/PONG health check; host
#            port 7878.  One connection stays on one replica: open one per
#            frame to spread frames.
#
# Modbus has no authentication.  Host ports of btpanel are published on
# 127.0.0.1 unless BT_PANEL_ADDR says otherwise (e.g. the address of the
# control network's interface):  BT_PANEL_ADDR=192.168.10.5 docker compose ...

name: backtrace

x-btserver: &btserver
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: backtrace/btserver:0.1.0
  restart: unless-stopped
  # btserver finishes the frame in flight on SIGTERM, 10 s at most.
  stop_grace_period: 15s
  read_only: true
  cap_drop: [ALL]
  security_opt: ["no-new-privileges:true"]

services:
  btserver:
    <<: *btserver
    command: ["--bind", "0.0.0.0", "--port", "7878", "--no-modbus"]
    expose: ["7878"]

  btpanel:
    <<: *btserver
    command: ["--bind", "0.0.0.0", "--port", "7878",
              "--modbus-bind", "0.0.0.0", "--modbus-port", "1502"]
    expose: ["7878", "1502"]
    ports:
      - "${BT_PANEL_ADDR:-127.0.0.1}:7879:7878"
      - "${BT_PANEL_ADDR:-127.0.0.1}:1502:1502"

  haproxy:
    # HAProxy 2.6, as Debian bookworm's (the version the test runs the same file with).
    image: haproxy:2.6
    volumes:
      - ./haproxy.cfg:/usr/local/etc/haproxy/haproxy.cfg:ro
    ports:
      - "${BT_LB_ADDR:-0.0.0.0}:7878:7878"
    depends_on: [btserver]
    restart: unless-stopped
    read_only: true
    cap_drop: [ALL]
    security_opt: ["no-new-privileges:true"]
