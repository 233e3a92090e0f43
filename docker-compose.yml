# R2R Supervisor deployment (README "Deployment"). One service per line:
#   R2R_SECRET_KEY=... docker-compose up -d                          # one line, SQLite in the r2r-data volume
#   R2R_SECRET_KEY=... POSTGRES_PASSWORD=... R2R_DB_URL=postgresql+psycopg://r2r:<password>@postgres:5432/r2r \
#     docker-compose --profile postgres up -d                        # the site set-up: PostgreSQL beside it
# More lines on the same PostgreSQL: another project per line with its own R2R_LINE_ID and R2R_PORT,
#   e.g. `docker-compose -p line2 up -d r2r` with R2R_LINE_ID=line-2 R2R_PORT=8001.
# Checked by `make test` with `docker-compose config` (Debian's docker-compose package).

services:
  r2r:
    build: .
    image: r2r-supervisor:latest
    restart: unless-stopped
    ports:
      - "${R2R_PORT:-8000}:8000"
    environment:
      - R2R_ENV=production
      - "R2R_SECRET_KEY=${R2R_SECRET_KEY:?set R2R_SECRET_KEY to a random value of at least 32 characters}"
      - R2R_LINE_ID=${R2R_LINE_ID:-line-1}
      - R2R_PLANT=${R2R_PLANT:-sim}
      - R2R_DISK_BUDGET_MB=${R2R_DISK_BUDGET_MB:-50000}
      # passed through only when set in the shell (unset: SQLite in the volume; a generated admin password)
      - R2R_DB_URL
      - R2R_ADMIN_PASSWORD
    volumes:
      - r2r-data:/var/lib/r2r
    # The control worker's real-time set-up (docs/RUNTIME.md): SCHED_FIFO needs CAP_SYS_NICE and an
    # rtprio limit; without them the worker runs at normal priority and says so in /api/v1/health
    # (worker.realtime). Remove both lines to run without real-time privileges.
    cap_add:
      - SYS_NICE
    ulimits:
      rtprio: 99
    healthcheck:
      test: ["CMD", "python", "-c", "import sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/api/v1/health', timeout=4).status != 200)"]
      interval: 30s
      timeout: 5s
      retries: 3
      start_period: 60s

  postgres:
    image: postgres:15
    profiles: ["postgres"]
    restart: unless-stopped
    environment:
      POSTGRES_USER: r2r
      POSTGRES_DB: r2r
      POSTGRES_PASSWORD: "${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD for the postgres profile}"
    volumes:
      - r2r-pg:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U r2r -d r2r"]
      interval: 10s
      timeout: 5s
      retries: 5

volumes:
  r2r-data:
  r2r-pg:
