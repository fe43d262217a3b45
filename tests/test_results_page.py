"""docs/results.md is the page of the last full `make demo` on the current shipped models:
it renders exactly from its data in docs/data/demo/, every figure it shows is there, and the
data came from today's models and the full demo's settings (metacal.bench.demo_page.stale;
the quick demo's end-to-end test shows the check failing on changed data)."""

from __future__ import annotations

from pathlib import Path

from metacal.bench import demo_page
from metacal.bench.demo import FULL

ROOT = Path(__file__).resolve().parents[1]


def test_docs_results_page_shows_the_current_demo():
    models = {"representation": ROOT / "metacal" / "models" / "default",
              "drag": ROOT / "metacal" / "models" / "drag"}
    assert demo_page.stale(ROOT / "docs", models, FULL) == [], (
        "regenerate it with `make demo` (metacal demo --docs docs)")
