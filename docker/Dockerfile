# The vehicle runtime: numpy, eclipse-zenoh, onnxruntime, pymavlink and usv-swarm -- no torch.
# The base is a build argument (a normal Python image by default); with a wheelhouse in
# docker/wheelhouse/ the install is offline (`pip install --no-index --find-links`).
ARG BASE=python:3.11-slim
FROM ${BASE}
ENV PYTHONDONTWRITEBYTECODE=1 PIP_DISABLE_PIP_VERSION_CHECK=1 USV_SWARM_MODEL=/opt/usv/models/ddqn.onnx
COPY docker/wheelhouse/ /wheelhouse/
COPY pyproject.toml README.md /src/
COPY runtime /src/runtime
COPY sim_bridge /src/sim_bridge
COPY trainer /src/trainer
RUN python3 -m venv /opt/usv \
 && if ls /wheelhouse/*.whl >/dev/null 2>&1; then \
      /opt/usv/bin/pip install --no-cache-dir --no-index --find-links /wheelhouse usv-swarm; \
    else \
      /opt/usv/bin/pip install --no-cache-dir /src; \
    fi \
 && rm -rf /wheelhouse /src \
 && (useradd --create-home --uid 1000 usv 2>/dev/null || adduser --disabled-password --uid 1000 usv)
COPY models /opt/usv/models
USER usv
WORKDIR /home/usv
ENTRYPOINT ["/opt/usv/bin/usv-swarm"]
CMD ["--help"]
