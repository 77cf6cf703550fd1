"""The reference of ``benchmarks/service.py``: a no-op FastAPI JSON endpoint.

One POST route validates a small JSON body with a pydantic model (a list of floats and a
string, the size of a LinUCB decide request) and returns a small JSON dict, with no I/O. It is
served exactly as ``sdm serve`` serves the service (``app/server.py``): ``uvicorn.run`` with an
import string and ``factory=True``, the same host, ``workers``, ``access_log=False`` and
``log_level="info"``, and uvicorn's defaults for everything else (``loop="auto"``: uvloop,
``http="auto"``: httptools), so the two differ only in what the application does.

    .venv/bin/python benchmarks/service/noop_app.py --port 8001 --workers 1
"""

from __future__ import annotations

import argparse
from pathlib import Path

import uvicorn
from fastapi import FastAPI
from pydantic import BaseModel

ROUTE = "/noop"


class Payload(BaseModel):
    values: list[float]
    name: str


def create_app() -> FastAPI:
    app = FastAPI(title="no-op reference")

    @app.post(ROUTE)
    async def noop(body: Payload) -> dict[str, str | int]:
        return {"name": body.name, "n": len(body.values), "status": "ok"}

    return app


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=8001)
    parser.add_argument("--workers", type=int, default=1)
    args = parser.parse_args()
    uvicorn.run(
        "noop_app:create_app",
        factory=True,
        host=args.host,
        port=args.port,
        workers=args.workers,
        access_log=False,
        log_level="info",
        app_dir=str(Path(__file__).parent),
    )


if __name__ == "__main__":
    main()
