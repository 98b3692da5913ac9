# The passive load balancer of docker/compose.yaml, beside HAProxy: Debian's nginx 1.22 with docker/nginx/nginx.conf,
# on the same base image as pedcast's (docker/base-images.sh makes it where no registry answers).
ARG BASE_IMAGE=debian:bookworm-slim
FROM ${BASE_IMAGE}
RUN apt-get update -qq && apt-get install -y -qq --no-install-recommends nginx-light >/dev/null && rm -rf /var/lib/apt/lists/*
COPY nginx.conf /etc/nginx/nginx.conf
# The check, as root, leaves root's temporary folders in /tmp: podman copies an image's /tmp into the tmpfs it
# mounts there (compose.yaml), where www-data could not write them.
RUN nginx -t -c /etc/nginx/nginx.conf && rm -rf /tmp/*
USER www-data
EXPOSE 8080 50051
STOPSIGNAL SIGQUIT
ENTRYPOINT ["nginx", "-g", "daemon off;", "-c", "/etc/nginx/nginx.conf"]
