"""docs/plugins.md's example plug-in is a working one: registered by reference, checked against the
contract on build, with its +MBA variant (both fusions) and its profile section."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parents[1] / "docs" / "plugins.md"


@pytest.fixture
def doc_plugin(tmp_path, monkeypatch):
    import mbabench.policies.registry as reg_mod
    from mbabench.policies import reset_registry

    code = re.search(r"```python\n(# my_policy/__init__.py\n.*?)```", DOC.read_text(), re.S).group(1)
    (tmp_path / "my_policy").mkdir()
    (tmp_path / "my_policy" / "__init__.py").write_text(code)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv(reg_mod.REFERENCES_ENV, "")
    monkeypatch.setattr(reg_mod.importlib.metadata, "entry_points", lambda **kw: [])  # only the reference
    reset_registry()
    yield
    reset_registry()
    sys.modules.pop("my_policy", None)


def test_the_documented_plugin_honours_the_contract_and_hosts_mba(doc_plugin):
    from mbabench.policies import build_policy, resolve_policy
    from mbabench.profiles import resolve_profile

    assert resolve_policy("my_policy:POLICY").name == "regression"
    assert resolve_policy("my_policy:POLICY_mba").name == "regression_mba"
    smoke = resolve_profile("smoke", {"regression.hidden": "8"})
    host = build_policy("regression", 4, 9, smoke)  # the contract check runs here
    for fusion in ("paper", "official"):
        mba = build_policy("regression_mba", 4, 9, resolve_profile("smoke", {"regression.hidden": "8", "mba.fusion": fusion}))
        assert mba.host.action_head.net[0].in_features == host.obs_feature_dim + (32 if fusion == "paper" else 0)
    assert host.action_head.net[0].out_features == 8
