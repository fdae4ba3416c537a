# Two images from one file. `--target boat` (the default, what a vehicle's computer runs: agent,
# router, keys, config, bridge): runtime/ and sim_bridge/mavlink/ only, with numpy,
# eclipse-zenoh, onnxruntime, pymavlink, their few helpers and cryptography (secure mode's
# signatures) -- no simulator, trainer or station, no torch, numba or aiohttp. `--target shore`: the whole package with the station's extra, for
# the simulated world and the ground station of the compose swarm. The base is a build argument (a
# normal Python image by default); with a wheelhouse in docker/wheelhouse/ the installs are
# offline (`pip install --no-index --find-links`). Build stages keep the wheelhouse and the
# sources out of both images.
ARG BASE=python:3.11-slim

FROM ${BASE} AS build-boat
ENV PIP_DISABLE_PIP_VERSION_CHECK=1
COPY docker/wheelhouse/ /wheelhouse/
COPY pyproject.toml README.md /src/
COPY runtime /src/runtime
COPY sim_bridge/__init__.py /src/sim_bridge/
COPY sim_bridge/mavlink /src/sim_bridge/mavlink
COPY usv_swarm /src/usv_swarm
# the shipped models are the package data of runtime.models (pyproject.toml)
COPY models /src/models
# the wheel's packages: pyproject.toml's [tool.usv-swarm] boat-packages, the boat's part only
RUN python3 -c "import re, tomllib; p = '/src/pyproject.toml'; t = open(p).read(); \
boat = tomllib.loads(t)['tool']['usv-swarm']['boat-packages']; \
open(p, 'w').write(re.sub(r'(?m)^packages = .*$', 'packages = ' + repr(boat).replace(chr(39), chr(34)), t))" \
 && python3 -m venv /opt/usv \
 && if ls /wheelhouse/*.whl >/dev/null 2>&1; then \
      /opt/usv/bin/pip install --no-cache-dir --no-compile --no-index --find-links /wheelhouse "/src[secure]"; \
    else \
      /opt/usv/bin/pip install --no-cache-dir --no-compile "/src[secure]"; \
    fi

FROM ${BASE} AS build-shore
ENV PIP_DISABLE_PIP_VERSION_CHECK=1
COPY docker/wheelhouse/ /wheelhouse/
COPY pyproject.toml README.md /src/
COPY runtime /src/runtime
COPY sim_bridge /src/sim_bridge
COPY trainer /src/trainer
COPY usv_swarm /src/usv_swarm
COPY models /src/models
RUN python3 -m venv /opt/usv \
 && if ls /wheelhouse/*.whl >/dev/null 2>&1; then \
      /opt/usv/bin/pip install --no-cache-dir --no-compile --no-index --find-links /wheelhouse "/src[station]"; \
    else \
      /opt/usv/bin/pip install --no-cache-dir --no-compile "/src[station]"; \
    fi

FROM ${BASE} AS shore
ENV PYTHONDONTWRITEBYTECODE=1
RUN (useradd --create-home --uid 1000 usv 2>/dev/null || adduser --disabled-password --uid 1000 usv)
COPY --from=build-shore /opt/usv /opt/usv
USER usv
WORKDIR /home/usv
ENTRYPOINT ["/opt/usv/bin/usv-swarm"]
CMD ["--help"]

FROM ${BASE} AS boat
ENV PYTHONDONTWRITEBYTECODE=1 USV_SWARM_MODEL=/opt/usv/models/ddqn.onnx
RUN (useradd --create-home --uid 1000 usv 2>/dev/null || adduser --disabled-password --uid 1000 usv)
COPY --from=build-boat /opt/usv /opt/usv
COPY models /opt/usv/models
USER usv
WORKDIR /home/usv
ENTRYPOINT ["/opt/usv/bin/usv-swarm"]
CMD ["--help"]
