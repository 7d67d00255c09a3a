# A stand-in for the nginx image where no registry is reachable: Debian's nginx-light, with the
# official image's template handling (/etc/nginx/templates/*.template -> conf.d/*.conf through
# envsubst of the variables that are set, so nginx's own $vars stay). docker/compose.yaml uses it
# when NGINX_IMAGE names it (scripts/containers.sh builds it).
ARG BASE_IMAGE=debian:bookworm-slim
FROM ${BASE_IMAGE}
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends nginx-light gettext-base \
    && rm -rf /var/lib/apt/lists/* /var/cache/apt/*.bin /etc/nginx/sites-enabled/* /usr/share/doc/* /usr/share/man/*
COPY docker/standins/nginx-entrypoint.sh /usr/local/bin/nginx-entrypoint.sh
STOPSIGNAL SIGQUIT
ENTRYPOINT ["/usr/local/bin/nginx-entrypoint.sh"]
CMD ["nginx", "-g", "daemon off;"]
