# diffnav server image: REST on 8000, gRPC on 50051, the bundled models, no torch.
# Build: docker build -t diffnav .   Run: docker run -p 8000:8000 -p 50051:50051 -v diffnav-data:/data diffnav

# --- build stage: wheels of the package and its base (serving) dependencies only -----------
FROM python:3.11-slim AS build
WORKDIR /src
COPY pyproject.toml README.md ./
COPY diffnav ./diffnav
COPY export ./export
COPY server ./server
COPY evaluation ./evaluation
RUN pip install --no-cache-dir --upgrade pip \
 && pip wheel --no-cache-dir --wheel-dir /wheels .

# --- runtime stage -------------------------------------------------------------------------
FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1
COPY --from=build /wheels /wheels
RUN pip install --no-cache-dir --no-index --find-links=/wheels diffnav \
 && rm -rf /wheels \
 && useradd --system --uid 10001 --home-dir /app --shell /usr/sbin/nologin diffnav \
 && mkdir -p /app /data && chown diffnav /data
WORKDIR /app
COPY --chown=diffnav models ./models
USER diffnav
VOLUME /data
EXPOSE 8000 50051
HEALTHCHECK --interval=10s --timeout=3s --start-period=20s --retries=3 \
  CMD ["python", "-c", "import urllib.request, sys; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=2).status != 200)"]
CMD ["diffnav", "serve", "--host", "0.0.0.0", "--http-port", "8000", "--grpc-port", "50051", "--models-dir", "/app/models", "--data-dir", "/data"]
