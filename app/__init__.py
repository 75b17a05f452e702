"""doorkit's FastAPI service: REST + WebSocket API over the pipeline, with storage in SQL and blobs on disk."""

__version__ = "0.1.0"
