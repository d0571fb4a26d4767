"""`mbabench report --format html`: one self-contained page, opened in headless Chromium."""

import numpy as np
import pytest
from chromium import Page, chromium
from report_tree import make_run

from mbabench import report
from mbabench.results import RunKey


def _results_with_videos(tmp_path):
    from mbabench.io import append_parquet  # noqa: F401  (make_run writes the eval rows)
    from mbabench.video import draw_frame, write_mp4

    out = tmp_path / "results"
    for seed in (0, 1):
        make_run(out, "metaworld/drawer-open", "dp3", seed, [0.0, 0.5, 0.6])
        make_run(out, "metaworld/drawer-open", "dp3_mba", seed, [0.0, 0.7, 0.8])
    frames = [draw_frame(np.full((64, 64, 3), 40 + 8 * k, np.uint8), k, k > 4) for k in range(8)]
    for policy in ("dp3", "dp3_mba"):
        folder = RunKey("metaworld/drawer-open", policy, "smoke", 1).folder(out)
        write_mp4(frames, folder / "videos" / "epoch0020_episode00.mp4")
    return out


def test_html_page_is_self_contained_with_tables_curves_and_videos(tmp_path):
    out = _results_with_videos(tmp_path)
    rep = report.build(out, fmt="html")
    page = out / "report" / "report.html"
    assert page in rep.files
    text = page.read_text()
    for table in ("table1", "table2", "appendix"):
        assert f'id="{table}"' in text
    assert text.count("<video") == 2 and "data:video/mp4;base64," in text and "data:image/png;base64," in text
    assert "src=\"http" not in text and "href=\"http" not in text  # nothing loaded from anywhere else


@pytest.mark.skipif(chromium() is None, reason="Debian's chromium is not installed (make system-deps installs it)")
def test_html_page_opens_in_headless_chromium_without_errors(tmp_path):
    pytest.importorskip("websocket")
    out = _results_with_videos(tmp_path)
    report.build(out, fmt="html")
    with Page() as page:
        page.open(out / "report" / "report.html")
        counts = page.evaluate("({tables: [...document.querySelectorAll('table.results')].map(t => t.id), "
                               "videos: document.querySelectorAll('video').length, "
                               "rows: document.querySelectorAll('#appendix tbody tr').length, "
                               "curves: document.querySelector('img.curves').naturalWidth})")
        # the first video decodes: its metadata (size) and first frame load
        video = page.evaluate("new Promise(done => { const v = document.querySelector('video');"
                              " const report = () => done({w: v.videoWidth, h: v.videoHeight, state: v.readyState,"
                              " error: v.error && v.error.code});"
                              " if (v.readyState >= 2) report(); else { v.addEventListener('loadeddata', report);"
                              " v.addEventListener('error', report); v.load(); } })")
        shot = page.screenshot(tmp_path / "report.png")
        assert page.errors == []
    assert {"table1", "table2", "appendix"} <= set(counts["tables"]) and counts["videos"] == 2 and counts["rows"] > 57 and counts["curves"] > 0
    assert video == {"w": 64, "h": 64, "state": video["state"], "error": None} and video["state"] >= 2
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 10_000
