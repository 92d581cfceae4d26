# One image for all three programs: simvehicle, swarm-agent and groundstation.
#
#   docker/build.sh              # online: the public python image, wheels from the index
#   OFFLINE=1 docker/build.sh    # offline: a debootstrap base image and a local wheelhouse
#
# build.sh runs `docker build` here (context: this folder) with BASE_IMAGE and OFFLINE, and
# then removes the build stage's image, which the classic builder leaves untagged.
# BASE_IMAGE is any Debian-like image with Python 3.11 and its venv module; the default is the
# public python image (docker/make-base-image.sh makes one with debootstrap where no registry
# can be reached). OFFLINE=1 installs from the wheelhouse alone (no package index); otherwise
# pip may also fetch from the index what the wheelhouse lacks.
ARG BASE_IMAGE=python:3.11-slim-bookworm

FROM ${BASE_IMAGE} AS build
# build.sh prunes the untagged image of this stage by this label
LABEL org.swarm-stack.stage=build
ARG OFFLINE=0
COPY wheelhouse /wheelhouse
RUN python3 -m venv /opt/swarm-stack \
 && /opt/swarm-stack/bin/pip install --no-cache-dir --disable-pip-version-check \
      $([ "$OFFLINE" = 1 ] && echo --no-index) --find-links /wheelhouse swarm-stack \
 && /opt/swarm-stack/bin/groundstation --help >/dev/null

# The wheelhouse stays in the build stage; the image gets only the installed environment.
FROM ${BASE_IMAGE}
COPY --from=build /opt/swarm-stack /opt/swarm-stack
ENV PATH=/opt/swarm-stack/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    MPLBACKEND=Agg
WORKDIR /runs
CMD ["groundstation", "--help"]
