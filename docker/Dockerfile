# evsched service image (not built on the development machine: it has no Docker daemon).
# Build from the project root:  docker build -f docker/Dockerfile -t evsched .
# Stage 1 builds wheels of the project and its dependencies; stage 2 installs them on a slim base.
FROM python:3.11-slim AS build
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
COPY pyproject.toml README.md ./
COPY solver_core ./solver_core
COPY service ./service
COPY evsched ./evsched
RUN pip wheel --wheel-dir /wheels "."

FROM python:3.11-slim AS runtime
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 \
    EVSCHED_DATABASE_URL=sqlite:////data/evsched.sqlite3 \
    EVSCHED_CLOCK=accelerated
RUN useradd --create-home --uid 10001 evsched && mkdir -p /data && chown evsched:evsched /data
COPY --from=build /wheels /wheels
RUN pip install --no-index --find-links /wheels evsched && rm -rf /wheels \
    && python -c "from solver_core.lagrange.kernels import warm_up; warm_up()"
# (compiles the numba kernels into the package's own cache while it is still writable)
USER evsched
WORKDIR /data
VOLUME ["/data"]
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s --start-period=20s --retries=3 \
  CMD ["python", "-c", "import urllib.request,sys; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4).status == 200 else 1)"]
# Settings come from EVSCHED_* environment variables (service/settings.py).
CMD ["evsched", "serve", "--host", "0.0.0.0"]
