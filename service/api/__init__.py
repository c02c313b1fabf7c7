"""The REST API (FastAPI): one router per resource under ``routers/``, assembled in ``app.py``."""

from .app import create_app

__all__ = ["create_app"]
