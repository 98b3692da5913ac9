#!/bin/sh
# The nginx container's entrypoint: nginx's upstreams (included by nginx.conf) from PEDCAST_REPLICAS, the replicas'
# addresses separated by spaces, written to /tmp (the root filesystem is read-only, /tmp a tmpfs), then nginx with
# the arguments given ("-t" checks the configuration). compose.yaml passes the fixed addresses of its subnet.
set -eu
: "${PEDCAST_REPLICAS:?set PEDCAST_REPLICAS to the replicas addresses, e.g. \"10.89.250.11 10.89.250.12 10.89.250.13\"}"
upstream() { # name port
    echo "upstream $1 {"
    for address in $PEDCAST_REPLICAS; do
        echo "    server $address:$2;"
    done
    echo "}"
}
{ upstream pedcast_rest 8080; upstream pedcast_grpc 50051; } > /tmp/upstreams.conf
exec nginx -c /etc/nginx/nginx.conf "$@"
