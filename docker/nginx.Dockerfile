# syntax=docker/dockerfile:1
# The balancer of docker/compose.yaml, for where nginx:1.27-alpine cannot be pulled: the same
# nginx.conf (bind-mounted by compose) runs on Debian's nginx-light.
#
#   docker build -f docker/nginx.Dockerfile --build-arg BASE=debian:bookworm-slim -t lipsync-lb docker
#   LIPSYNC_LB_IMAGE=lipsync-lb docker compose -f docker/compose.yaml up -d
#
# BASE is the image to start from: by default the official nginx image, which this leaves as it is
# (compose uses that image directly, so nobody needs this file where a registry can be reached), or
# any Debian bookworm image, which gets nginx-light (HTTP/2, gRPC proxying, gzip: what nginx.conf
# uses) and wget (compose's health check). .ci/image builds it on local/debian:bookworm with host
# networking; apt fetches over plain HTTP with signed indexes, so no CA bundle is needed.
#
# nginx.conf keeps every file nginx writes under /tmp (pid, temp dirs), so it runs with a read-only
# root file system and the tmpfs mounts compose declares. Without a `user` directive the master
# starts as root and its workers run as nobody, as in the official image's build (whose own user is
# nginx).

ARG BASE=nginx:1.27-alpine

FROM ${BASE}
# policy-rc.d: the package's postinst must not start nginx inside the build (on the host's port 80,
# with host networking). apt-get clean: a base made by debootstrap keeps the downloaded packages
# (the official images' docker-clean hook is not there). Debian's nginx logs to stderr until it
# has read nginx.conf, which sends both logs to the container's output too.
# hadolint ignore=DL3008
RUN if ! command -v nginx >/dev/null; then \
      printf '#!/bin/sh\nexit 101\n' >/usr/sbin/policy-rc.d && chmod +x /usr/sbin/policy-rc.d \
      && apt-get update && apt-get install -y --no-install-recommends nginx-light wget \
      && apt-get clean && rm -rf /var/lib/apt/lists/* /usr/sbin/policy-rc.d; \
    fi
EXPOSE 8000 50051
# SIGQUIT: nginx's graceful stop (finish the requests in flight), as in the official image.
STOPSIGNAL SIGQUIT
CMD ["nginx", "-g", "daemon off;"]
