"""Structured logs: every record is one JSON object carrying its `extra` fields."""

import json
import logging

from diffnav_server.logging_setup import JsonFormatter


def test_json_formatter_keeps_extra_fields_and_exceptions():
    record = logging.makeLogRecord(
        {
            "name": "diffnav.server.rest",
            "levelname": "INFO",
            "msg": "request %s",
            "args": ("done",),
            "status": 422,
            "path": "/v1/plan",
        }
    )
    entry = json.loads(JsonFormatter().format(record))
    assert (
        entry["msg"] == "request done"
        and entry["level"] == "info"
        and entry["logger"] == "diffnav.server.rest"
    )
    assert (entry["status"], entry["path"]) == (422, "/v1/plan")
    assert entry["ts"].endswith("Z") and "args" not in entry
    try:
        raise ValueError("boom")
    except ValueError:
        import sys

        failed = logging.makeLogRecord({"msg": "crash", "exc_info": sys.exc_info()})
    assert "ValueError: boom" in json.loads(JsonFormatter().format(failed))["exc"]
