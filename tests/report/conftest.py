"""The results tree most report tests read."""

import pytest
from report_tree import make_run


@pytest.fixture
def results(tmp_path):
    out = tmp_path / "results"
    make_run(out, "metaworld/disassemble", "dp3", 0, [0.0, 0.2, 0.4, 0.6, 0.8, 1.0, 0.5])  # top-5 66, final 50, best @50
    make_run(out, "metaworld/disassemble", "dp3", 1, [0.5] * 5)  # 50
    make_run(out, "metaworld/disassemble", "dp3", 2, [0.58] * 5 + [0.1])  # 58
    make_run(out, "metaworld/shelf-place", "dp3", 0, [0.4])  # 40 (one evaluation: top-5 = mean of what exists)
    make_run(out, "metaworld/shelf-place", "dp3", 1, [0.6, 0.6])  # 60 (seed 2 missing)
    make_run(out, "metaworld/disassemble", "dp3_mba", 0, [0.9] * 5)  # 90
    return out
