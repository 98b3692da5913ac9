# Three pedcast replicas behind HAProxy (docker/haproxy/haproxy.cfg says why HAProxy), REST and gRPC each on one
# port of the load balancer, bound to loopback; beside it nginx, the passive balancer (docker/nginx/nginx.conf):
#   make image && podman-compose -f docker/compose.yaml up -d      # or: docker compose -f docker/compose.yaml up -d
#   curl -s localhost:8080/readyz          REST through the LB      (PEDCAST_LB_REST_PORT)
#   grpc on localhost:50051                gRPC through the LB      (PEDCAST_LB_GRPC_PORT)
#   curl -s 'localhost:8404/stats;csv'     HAProxy's per-replica counts (PEDCAST_LB_STATS_PORT)
#   curl -s localhost:8081/readyz          REST through nginx      (PEDCAST_NGINX_REST_PORT)
#   grpc on localhost:50061                gRPC through nginx      (PEDCAST_NGINX_GRPC_PORT)
# `make deploy-test` runs it under load, kills and rolls replicas (docker/deploy-test.py).

x-pedcast: &pedcast
  image: ${PEDCAST_IMAGE:-pedcast:latest}
  read_only: true
  cap_drop: [ALL]
  security_opt: ["no-new-privileges:true"]
  environment:
    # On SIGTERM: /readyz 503 at once and for 2 s more of serving (HAProxy checks every 500 ms and takes a replica
    # out after 2 failed checks), then the listeners close and what is in flight gets up to 20 s.
    PEDCAST_DRAIN_DELAY_S: "2"
    PEDCAST_DRAIN_TIMEOUT_S: "20"
    PEDCAST_POOL_SIZE: "${PEDCAST_POOL_SIZE:-1}"
  # More than drain delay + drain timeout (22 s), so the engine never SIGKILLs a draining replica.
  stop_grace_period: 30s
  # A replica that dies (crash, OOM kill: exit status ≠ 0) is started again; one stopped on purpose is not.
  restart: on-failure

# Fixed replica addresses, for nginx (it resolves names once, at start; a restarted container would otherwise get
# a new address), on the subnet PEDCAST_SUBNET.0/24 (10.89.250 by default; docker/deploy-test.py picks a free one a
# run, with a project name of its own, so that two stacks on one machine, or a stale network, never collide).
# HAProxy finds the replicas by name.
networks:
  default:
    ipam:
      config:
        - subnet: ${PEDCAST_SUBNET:-10.89.250}.0/24

services:
  pedcast-1:
    <<: *pedcast
    networks:
      default:
        ipv4_address: ${PEDCAST_SUBNET:-10.89.250}.11
  pedcast-2:
    <<: *pedcast
    networks:
      default:
        ipv4_address: ${PEDCAST_SUBNET:-10.89.250}.12
  pedcast-3:
    <<: *pedcast
    networks:
      default:
        ipv4_address: ${PEDCAST_SUBNET:-10.89.250}.13
  lb:
    image: pedcast-lb:latest
    build:
      context: haproxy
      args:
        BASE_IMAGE: ${BASE_IMAGE:-debian:bookworm-slim}
    read_only: true
    depends_on: [pedcast-1, pedcast-2, pedcast-3]
    ports:
      - "127.0.0.1:${PEDCAST_LB_REST_PORT:-8080}:8080"
      - "127.0.0.1:${PEDCAST_LB_GRPC_PORT:-50051}:50051"
      - "127.0.0.1:${PEDCAST_LB_STATS_PORT:-8404}:8404"
      # gRPC with no health checks (haproxy.cfg: for the deployment test)
      - "127.0.0.1:${PEDCAST_LB_GRPC_UNCHECKED_PORT:-50052}:50052"
    stop_grace_period: 10s
  nginx:
    image: pedcast-nginx:latest
    build:
      context: nginx
      args:
        BASE_IMAGE: ${BASE_IMAGE:-debian:bookworm-slim}
    read_only: true
    tmpfs: [/tmp]
    # The replicas' fixed addresses, written into nginx's upstreams when it starts (docker/nginx/start.sh).
    environment:
      PEDCAST_REPLICAS: "${PEDCAST_SUBNET:-10.89.250}.11 ${PEDCAST_SUBNET:-10.89.250}.12 ${PEDCAST_SUBNET:-10.89.250}.13"
    depends_on: [pedcast-1, pedcast-2, pedcast-3]
    ports:
      - "127.0.0.1:${PEDCAST_NGINX_REST_PORT:-8081}:8080"
      - "127.0.0.1:${PEDCAST_NGINX_GRPC_PORT:-50061}:50051"
    # SIGQUIT (its STOPSIGNAL) lets nginx finish what is in flight.
    stop_grace_period: 10s
