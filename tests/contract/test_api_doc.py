"""docs/API.md is the repository's copy of the wire contract: equal to ../shared/spec/API.md wherever that
lies beside the checkout (so the copy never drifts), else at least a whole v1.1 contract."""

import re

import pytest
from repo_paths import REPO

COPY = REPO / "docs" / "API.md"
SHARED = REPO.parent / "shared" / "spec" / "API.md"
SECTIONS = ("Conventions", "Maps", "Scans", "Localize", "Plan", "Replanning sessions",
            "Service endpoints", "Access", "Errors")


@pytest.mark.skipif(not SHARED.exists(), reason="no ../shared/spec beside this checkout")
def test_copy_equals_the_shared_contract():
    assert COPY.read_bytes() == SHARED.read_bytes(), "docs/API.md drifted: copy ../shared/spec/API.md over it"


def test_copy_is_the_whole_v1_1_contract():
    text = COPY.read_text(encoding="utf-8")
    assert text.splitlines()[0] == "# diffnav wire contract, v1.1"
    assert re.findall(r"^## (.+)$", text, flags=re.M) == list(SECTIONS)
    routes = ("POST /v1/maps", "POST /v1/localize", "POST /v1/plan", "POST /v1/sessions", "GET /v1/models")
    assert all(route in text for route in routes)
    assert '{"error": {"code": str, "message": str}}' in text
