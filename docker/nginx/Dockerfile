# The passive load balancer of docker/compose.yaml, beside HAProxy: Debian's nginx 1.22 with docker/nginx/nginx.conf,
# on the same base image as pedcast's (docker/base-images.sh makes it where no registry answers).
ARG BASE_IMAGE=debian:bookworm-slim
FROM ${BASE_IMAGE}
RUN apt-get update -qq && apt-get install -y -qq --no-install-recommends nginx-light >/dev/null && rm -rf /var/lib/apt/lists/*
COPY nginx.conf /etc/nginx/nginx.conf
COPY start.sh /usr/local/bin/pedcast-nginx
# The check (on example addresses), as root, leaves root's temporary folders in /tmp: podman copies an image's /tmp
# into the tmpfs it mounts there (compose.yaml), where www-data could not write them.
RUN PEDCAST_REPLICAS="10.0.0.11 10.0.0.12 10.0.0.13" pedcast-nginx -t && rm -rf /tmp/*
USER www-data
EXPOSE 8080 50051
STOPSIGNAL SIGQUIT
ENTRYPOINT ["pedcast-nginx", "-g", "daemon off;"]
