"""The ASGI app uvicorn imports (`service.main:app`), built from WORLDPLAN_* settings."""

from worldplan.service.app import create_app

app = create_app()
