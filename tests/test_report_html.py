"""report.html renders in headless Chromium with every image loaded (skipped without Chromium)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from report_fixtures import synthetic_report, write_run

from dbql_cli.cli import main

REPO = Path(__file__).resolve().parents[1]
BROWSER = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")

pytestmark = [
    pytest.mark.skipif(BROWSER is None, reason="Chromium not installed (apt-get install -y chromium)"),
    pytest.mark.xdist_group("synthetic-report"),  # make test's --dist loadgroup (built_once)
]


def test_report_renders_without_missing_images(tmp_path):
    out = synthetic_report().report  # every figure kind (test_report_cli's report)
    figures = len(list((out / "figures").glob("*.png")))
    assert figures > 5
    shot = tmp_path / "shot.png"
    res = subprocess.run(
        ["bash", str(REPO / "scripts" / "screenshot_report.sh"), str(out), str(shot)],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    assert f'data-image-check="ok {figures}/{figures}"' in res.stdout
    with Image.open(shot) as im:
        assert im.size == (1280, 6000)
        # not a blank page: the screenshot has many colours (plots, tables)
        assert len(im.convert("RGB").getcolors(maxcolors=1 << 20) or []) > 100


def test_a_broken_image_is_detected(tmp_path):
    # the page's own check must be able to fail: corrupt one embedded image
    write_run(tmp_path / "runs" / "r", np.r_[np.full(100, -20.0), np.full(200, 100.0)])
    out = tmp_path / "runs" / "report"
    assert main(["report", str(tmp_path / "runs"), "-q", "--figures", "training"]) == 0
    page = out / "report.html"
    text = page.read_text()
    start = text.index("data:image/png;base64,") + len("data:image/png;base64,")
    page.write_text(text[:start] + "AAAA" + text[start + 4 :])
    res = subprocess.run(
        ["bash", str(REPO / "scripts" / "screenshot_report.sh"), str(out), str(tmp_path / "s.png")],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert res.returncode == 1 and 'data-image-check="broken 1/2"' in res.stdout
