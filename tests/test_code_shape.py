"""scripts/code_shape.py's AST measures, on a tiny module (pylint's check is not run here)."""

import importlib.util
import sys
import textwrap
from pathlib import Path

SCRIPT = Path(__file__).resolve().parent.parent / "scripts" / "code_shape.py"

SOURCE = textwrap.dedent(
    """
    import numpy as np


    def short(a):
        return max(a, 1)


    class Twin:
        def long(self, vf, k, k_max, v_min, *rest, **kw):
            x = 1
            y = 2
            speed = max(min(v_min, vf), vf * (1.0 - k / k_max))
            wide = np.full(x, y, *rest, dtype=float, **kw)
            return speed, wide


    def not_greenshields(w, pos, length):
        return w * (1.0 - pos / length)
    """
)


def _load():
    spec = importlib.util.spec_from_file_location("code_shape", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def test_widest_call_and_longest_function(tmp_path):
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "mod.py").write_text(SOURCE)
    report = _load().measure(tmp_path, ["pkg"], pylint=False)
    c = report["widest_calls"][0]  # x, y, *rest, dtype=, **kw: 5 (a starred one counts 1)
    assert (c["n_args"], c["callee"], c["where"]) == (5, "np.full", "pkg/mod.py:14")
    f = report["longest_functions"][0]  # def to return: 6 lines
    assert (f["n_lines"], f["name"], f["where"]) == (6, "Twin.long", "pkg/mod.py:10")
    # 19 lines (the leading blank one included), 12 of them not blank
    assert report["modules"] == [{"path": "pkg/mod.py", "lines": 19, "non_blank": 12}]


def test_greenshields_counted_once_and_clipped():
    shape = _load().scan_source(SOURCE, "mod.py")
    hits = [(h.pattern, h.where, h.note) for h in shape.hits]
    # the clipped speed counts; 1 - pos / length (no jam density) does not
    assert hits == [("greenshields", "mod.py:13", "clipped")]


def test_compare_puts_both_reports_side_by_side(tmp_path):
    shape = _load()
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "m.py").write_text(SOURCE)
    before = shape.measure(tmp_path, ["pkg"], pylint=False)
    (tmp_path / "pkg" / "m.py").write_text(SOURCE.replace(", **kw)", ")"))
    now = shape.measure(tmp_path, ["pkg"], pylint=False)
    table = shape.compare(before, now)
    assert "| widest call [arguments] | 5 (`np.full`) | 4 (`np.full`) |" in table
    assert "| places of Greenshields speed v = v_free (1 - k / k_max) | 1 | 1 |" in table
