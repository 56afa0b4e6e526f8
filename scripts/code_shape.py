"""The code's shape, measured: call widths, function lengths, equation copies, module sizes.

    python scripts/code_shape.py    # this checkout's carshare_env, agents and baselines
    python scripts/code_shape.py --root /path/to/other/checkout --json shape.json
    python scripts/code_shape.py --no-pylint carshare_env/core
    python scripts/code_shape.py --compare before.json    # a before/after table against a report

Prints a Markdown report of the source roots (folders, relative to ``--root``; default
``carshare_env agents baselines``, the folders of the three installed packages) and, with
``--json PATH``, writes the same numbers (with the full lists) as JSON. The measures:

- **Widest call**: the call expression with the most arguments, positional plus keyword
  (``*args`` and ``**kwargs`` count 1 each), with its callee and ``file:line``.
- **Longest function**: a ``def`` (function or method, nested ones included) from its ``def``
  line to its last line (decorators not counted).
- **Lines per module**: total and non-blank lines of every module; the Markdown shows the
  modules of ``--modules-of`` (default ``carshare_env/core``) and every package's totals
  (a folder's modules, its subfolders included).
- **Equation definitions**: the places that compute one of the model's equations
  (notation of ``docs/model.md``), found by the AST patterns below. Each hit is listed with
  ``file:line`` so that it can be checked by hand; an equation's count is the number of
  distinct lines that hold a hit of one of its patterns. The patterns are syntactic: an
  equation written in another algebraic form, or spread over names they do not follow, is
  not counted (the checked-by-hand forms are those of the project).

  - Greenshields' speed ``v = v_free (1 - k / k_max)`` (clipped at ``v_min``):

    - ``greenshields``: a product ``X * (1 - A / B)`` (either operand order; ``1`` or ``1.0``)
      whose divisor ``B`` names the jam density (its source matches ``k_max``, ``kmax`` or
      ``jam``, any case). A hit inside a ``max(...)`` / ``np.maximum(...)`` call of the same
      expression is marked *clipped*.

  - eq. 2, the AoI-weighted travel time ``T = (T_dyn - T_free) exp(-beta AoI) + T_free``:

    - ``eq2-fade``: a sum ``(A - B) * F + B`` in any operand order, where both ``B`` are the
      same expression and name the free-flow time (its source matches ``free``, any case): the
      fade of a travel time toward its prior, whatever ``F`` is (``np.exp(...)``, a table
      entry, a parameter). Without the name test, every linear interpolation
      ``a + f * (b - a)`` would count;
    - ``eq2-factor``: a call of ``exp`` (``np.exp``, ``math.exp``, ``exp``) whose argument is
      ``-beta * X`` or ``-(beta * X)``, ``beta`` being any name or attribute containing
      ``beta`` (the factor, also where it is tabulated apart from the fade).

  - The spatial mean AoI ``mean_m (t - u'_m)``:

    - ``mean-aoi``: a subtraction ``t - M`` whose left is a time (a name or attribute ``t``)
      and whose right ``M`` is a mean: ``X.mean()``, ``np.mean(X)`` / ``np.average(X)`` /
      ``np.nanmean(X)``, a division whose numerator calls ``sum`` / ``pairwise_sum`` /
      ``np.sum`` / ``X.sum()``, or a local name assigned such a mean in the same function;
    - ``mean-of-aoi``: a mean (as above) of ``t - X`` or of an ``aoi(...)`` call.

- **Repeated code**: pylint's duplicate-code check (R0801) on the roots, run from ``--root``
  (``pylint --disable=all --enable=duplicate-code``; ``--min-similarity-lines`` 4 unless
  given): the number of messages, the duplicated lines (pylint's own ``nb duplicated lines``:
  each chunk's length times its copies beyond the first) and each message's places and chunk
  length (pylint skips comments, docstrings, imports and signatures, so a chunk can span more
  lines in one place than in another; the length is that of the first place). pylint must be
  installed (the ``dev`` extra); ``--no-pylint`` skips it.
"""

from __future__ import annotations

import argparse
import ast
import json
import re
import subprocess
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

DEFAULT_ROOTS = ("carshare_env", "agents", "baselines")
DEFAULT_MODULES_OF = "carshare_env/core"
JAM_NAME = re.compile(r"k_?max|jam", re.IGNORECASE)
FREE_NAME = re.compile(r"free", re.IGNORECASE)
TIME_NAMES = frozenset({"t"})
SUM_CALLS = frozenset({"sum", "pairwise_sum", "nansum"})
MEAN_CALLS = frozenset({"mean", "average", "nanmean"})
EQUATIONS = {
    "greenshields": "Greenshields speed v = v_free (1 - k / k_max), clipped at v_min",
    "eq2": "eq. 2, T = (T_dyn - T_free) exp(-beta AoI) + T_free",
    "mean_aoi": "spatial mean AoI, mean over edges of t - u'",
}
PATTERN_EQUATION = {
    "greenshields": "greenshields",
    "eq2-fade": "eq2",
    "eq2-factor": "eq2",
    "mean-aoi": "mean_aoi",
    "mean-of-aoi": "mean_aoi",
}


@dataclass
class Call:
    n_args: int
    callee: str
    where: str


@dataclass
class Function:
    n_lines: int
    name: str
    where: str


@dataclass
class Hit:
    pattern: str
    where: str
    code: str
    note: str = ""


@dataclass
class Module:
    path: str
    lines: int
    non_blank: int


@dataclass
class ModuleShape:
    calls: list[Call] = field(default_factory=list)
    functions: list[Function] = field(default_factory=list)
    hits: list[Hit] = field(default_factory=list)


def _name(node: ast.AST) -> str:
    """The last name of a callee or operand (``np.maximum`` -> ``maximum``), else ``""``."""
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        return node.attr
    return ""


def _same(a: ast.AST, b: ast.AST) -> bool:
    return ast.dump(a) == ast.dump(b)


def _is_one(node: ast.AST) -> bool:
    return isinstance(node, ast.Constant) and type(node.value) in (int, float) and node.value == 1


def _is_time(node: ast.AST) -> bool:
    return _name(node) in TIME_NAMES


def _mean_operand(node: ast.AST) -> ast.AST | None:
    """The averaged expression if ``node`` is a mean (see the module docstring), else None.

    A division by a count returns its numerator (the averaged expression is inside it).
    """
    if isinstance(node, ast.Call) and _name(node.func) in MEAN_CALLS:
        if isinstance(node.func, ast.Attribute) and not node.args:
            return node.func.value  # X.mean()
        if node.args:
            return node.args[0]  # np.mean(X)
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Div):
        for sub in ast.walk(node.left):
            if isinstance(sub, ast.Call) and _name(sub.func) in SUM_CALLS:
                return node.left
    return None


def _greenshields(node: ast.BinOp) -> bool:
    if not isinstance(node.op, ast.Mult):
        return False
    for factor in (node.left, node.right):
        if (
            isinstance(factor, ast.BinOp)
            and isinstance(factor.op, ast.Sub)
            and _is_one(factor.left)
            and isinstance(factor.right, ast.BinOp)
            and isinstance(factor.right.op, ast.Div)
            and JAM_NAME.search(ast.unparse(factor.right.right))
        ):
            return True
    return False


def _fade(node: ast.BinOp) -> bool:
    if not isinstance(node.op, ast.Add):
        return False
    for prod, prior in ((node.left, node.right), (node.right, node.left)):
        if isinstance(prod, ast.BinOp) and isinstance(prod.op, ast.Mult):
            for diff in (prod.left, prod.right):
                if (
                    isinstance(diff, ast.BinOp)
                    and isinstance(diff.op, ast.Sub)
                    and _same(diff.right, prior)
                    and FREE_NAME.search(ast.unparse(prior))
                ):
                    return True
    return False


def _has_beta(node: ast.AST) -> bool:
    return "beta" in _name(node).lower()


def _exp_factor(node: ast.Call) -> bool:
    if _name(node.func) != "exp" or len(node.args) != 1:
        return False
    arg = node.args[0]
    if isinstance(arg, ast.UnaryOp) and isinstance(arg.op, ast.USub):
        inner = arg.operand  # -(beta * X) or -beta
        if _has_beta(inner):
            return True
        return (
            isinstance(inner, ast.BinOp)
            and isinstance(inner.op, ast.Mult)
            and (_has_beta(inner.left) or _has_beta(inner.right))
        )
    if isinstance(arg, ast.BinOp) and isinstance(arg.op, ast.Mult):
        return any(
            isinstance(f, ast.UnaryOp) and isinstance(f.op, ast.USub) and _has_beta(f.operand)
            for f in (arg.left, arg.right)
        )
    return False


class _Visitor(ast.NodeVisitor):
    """One module's calls, functions and equation hits."""

    def __init__(self, rel: str, source: str):
        self.rel, self.source = rel, source
        self.shape = ModuleShape()
        self.scope: list[str] = []
        self.means: list[set[str]] = [set()]  # local names bound to a mean, per function
        self.clip_depth = 0  # inside max(...) / np.maximum(...)

    def _where(self, node: ast.AST) -> str:
        return f"{self.rel}:{node.lineno}"

    def _hit(self, pattern: str, node: ast.AST, note: str = "") -> None:
        code = " ".join((ast.get_source_segment(self.source, node) or ast.unparse(node)).split())
        self.shape.hits.append(Hit(pattern, self._where(node), code, note))

    def _function(self, node: ast.FunctionDef | ast.AsyncFunctionDef) -> None:
        name = ".".join([*self.scope, node.name])
        n_lines = node.end_lineno - node.lineno + 1
        self.shape.functions.append(Function(n_lines, name, self._where(node)))
        self.scope.append(node.name)
        self.means.append(set())
        self.generic_visit(node)
        self.means.pop()
        self.scope.pop()

    visit_FunctionDef = visit_AsyncFunctionDef = _function

    def visit_ClassDef(self, node: ast.ClassDef) -> None:
        self.scope.append(node.name)
        self.generic_visit(node)
        self.scope.pop()

    def visit_Assign(self, node: ast.Assign) -> None:
        if _mean_operand(node.value) is not None:
            self.means[-1].update(t.id for t in node.targets if isinstance(t, ast.Name))
        self.generic_visit(node)

    def visit_Call(self, node: ast.Call) -> None:
        callee = ast.unparse(node.func)
        if len(callee) > 60:
            callee = callee[:57] + "..."
        self.shape.calls.append(
            Call(len(node.args) + len(node.keywords), callee, self._where(node))
        )
        if _exp_factor(node):
            self._hit("eq2-factor", node)
        operand = _mean_operand(node)
        if operand is not None:
            self._mean_of_aoi(node, operand)
        clip = _name(node.func) in ("max", "maximum")
        self.clip_depth += clip
        self.generic_visit(node)
        self.clip_depth -= clip

    def _mean_of_aoi(self, node: ast.AST, operand: ast.AST) -> None:
        for sub in ast.walk(operand):
            if (
                isinstance(sub, ast.BinOp) and isinstance(sub.op, ast.Sub) and _is_time(sub.left)
            ) or (isinstance(sub, ast.Call) and _name(sub.func) == "aoi"):
                self._hit("mean-of-aoi", node)
                return

    def visit_BinOp(self, node: ast.BinOp) -> None:
        if _greenshields(node):
            self._hit("greenshields", node, "clipped" if self.clip_depth else "not clipped")
        if _fade(node):
            self._hit("eq2-fade", node)
        if isinstance(node.op, ast.Sub) and _is_time(node.left):
            right = node.right
            if _mean_operand(right) is not None:
                self._hit("mean-aoi", node)
            elif isinstance(right, ast.Name) and right.id in self.means[-1]:
                self._hit("mean-aoi", node, f"{right.id} is a mean")
        if isinstance(node.op, ast.Div):
            operand = _mean_operand(node)
            if operand is not None:
                self._mean_of_aoi(node, operand)
        self.generic_visit(node)


def scan_source(source: str, rel: str) -> ModuleShape:
    """The calls, functions and equation hits of one module's source (``rel``: its path)."""
    visitor = _Visitor(rel, source)
    visitor.visit(ast.parse(source, filename=rel))
    return visitor.shape


def module_lines(source: str, rel: str) -> Module:
    lines = source.splitlines()
    return Module(rel, len(lines), sum(1 for line in lines if line.strip()))


def python_files(root: Path, folders: list[str]) -> list[Path]:
    files: list[Path] = []
    for folder in folders:
        path = root / folder
        if path.is_file():
            files.append(path)
        else:
            files.extend(p for p in path.rglob("*.py") if "__pycache__" not in p.parts)
    return sorted(set(files))


def package_totals(modules: list[Module]) -> list[dict]:
    """Every folder's module count, lines and non-blank lines (its subfolders included)."""
    totals: dict[str, dict] = {}
    for m in modules:
        parts = Path(m.path).parts[:-1]
        for i in range(1, len(parts) + 1):
            t = totals.setdefault("/".join(parts[:i]), {"modules": 0, "lines": 0, "non_blank": 0})
            t["modules"] += 1
            t["lines"] += m.lines
            t["non_blank"] += m.non_blank
    return [{"package": k, **v} for k, v in sorted(totals.items())]


def equation_counts(hits: list[Hit]) -> dict[str, int]:
    """Per equation, the number of distinct lines holding a hit of one of its patterns."""
    places: dict[str, set[str]] = {eq: set() for eq in EQUATIONS}
    for h in hits:
        places[PATTERN_EQUATION[h.pattern]].add(h.where)
    return {eq: len(p) for eq, p in places.items()}


_MSG = re.compile(r"^\S+:\d+:\d+: R0801: Similar lines in (\d+) files$")
_RANGE = re.compile(r"^==([\w.]+):\[(\d+):(\d+)\]$")
_NB_DUP = re.compile(r"^\|nb duplicated lines\s*\|([\d.]+)\s*\|")


def run_pylint(root: Path, folders: list[str], min_lines: int) -> dict:
    """pylint's duplicate-code messages on ``folders``, run from ``root``.

    Each message: its chunk's length in lines and its places (``module:first-last``, 1-based,
    inclusive; pylint prints 0-based half-open ranges).
    """
    cmd = [
        sys.executable, "-m", "pylint", "--disable=all", "--enable=duplicate-code",
        f"--min-similarity-lines={min_lines}", "--reports=y", "--persistent=n",
        "--score=n", *folders,
    ]  # fmt: skip
    out = subprocess.run(cmd, cwd=root, capture_output=True, text=True).stdout
    version = subprocess.run(
        [sys.executable, "-m", "pylint", "--version"], capture_output=True, text=True
    ).stdout.split("\n")[0]
    messages: list[dict] = []
    nb_duplicated = None
    for line in out.splitlines():
        if _MSG.match(line):
            messages.append({"lines": 0, "places": []})
        elif (m := _RANGE.match(line)) and messages:
            start, end = int(m.group(2)), int(m.group(3))
            if not messages[-1]["places"]:
                messages[-1]["lines"] = end - start
            messages[-1]["places"].append(f"{m.group(1)}:{start + 1}-{end}")
        elif m := _NB_DUP.match(line):
            nb_duplicated = int(float(m.group(1)))
    messages.sort(key=lambda d: (-d["lines"], d["places"]))
    chunk_sum = sum(d["lines"] for d in messages)
    return {
        "pylint": version,
        "min_similarity_lines": min_lines,
        "messages": len(messages),
        "duplicated_lines": nb_duplicated if nb_duplicated is not None else chunk_sum,
        "chunk_lines_sum": chunk_sum,
        "list": messages,
    }


def _commit(root: Path) -> str:
    out = subprocess.run(
        ["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    )
    return out.stdout.strip() or "unknown"


def measure(root: Path, folders: list[str], pylint: bool = True, min_lines: int = 4) -> dict:
    """Every measure of the module docstring on ``folders`` of ``root``, as one dict."""
    shape = ModuleShape()
    modules: list[Module] = []
    for path in python_files(root, folders):
        rel = path.relative_to(root).as_posix()
        source = path.read_text(encoding="utf-8")
        one = scan_source(source, rel)
        shape.calls += one.calls
        shape.functions += one.functions
        shape.hits += one.hits
        modules.append(module_lines(source, rel))
    shape.calls.sort(key=lambda c: (-c.n_args, c.where))
    shape.functions.sort(key=lambda f: (-f.n_lines, f.where))
    modules.sort(key=lambda m: (-m.non_blank, m.path))
    return {
        "root": str(root),
        "commit": _commit(root),
        "folders": folders,
        "widest_calls": [asdict(c) for c in shape.calls[:20]],
        "longest_functions": [asdict(f) for f in shape.functions[:20]],
        "equations": {
            "counts": equation_counts(shape.hits),
            "hits": [asdict(h) for h in shape.hits],
        },
        "modules": [asdict(m) for m in modules],
        "packages": package_totals(modules),
        "duplicate_code": run_pylint(root, folders, min_lines) if pylint else None,
    }


def markdown(report: dict, top: int = 5, modules_of: str = DEFAULT_MODULES_OF) -> str:
    """The report as Markdown: the top ``top`` calls and functions, ``modules_of``'s modules."""
    out = [f"# Code shape of {', '.join(report['folders'])} at {report['commit']}", ""]
    calls, funcs = report["widest_calls"], report["longest_functions"]
    out += ["## Widest calls", "", "| args | callee | where |", "|---:|---|---|"]
    out += [f"| {c['n_args']} | `{c['callee']}` | {c['where']} |" for c in calls[:top]]
    out += ["", "## Longest functions", "", "| lines | function | where |", "|---:|---|---|"]
    out += [f"| {f['n_lines']} | `{f['name']}` | {f['where']} |" for f in funcs[:top]]
    out += ["", "## Equation definitions", ""]
    counts, hits = report["equations"]["counts"], report["equations"]["hits"]
    for eq, title in EQUATIONS.items():
        out.append(f"- **{title}**: {counts[eq]} places")
        for h in hits:
            if PATTERN_EQUATION[h["pattern"]] == eq:
                note = f", {h['note']}" if h["note"] else ""
                out.append(f"  - {h['where']} ({h['pattern']}{note}): `{h['code'][:100]}`")
    sel = [m for m in report["modules"] if m["path"].startswith(modules_of.rstrip("/") + "/")]
    out += ["", f"## Lines per module of {modules_of}", ""]
    out += ["| module | non-blank | lines |", "|---|---:|---:|"]
    out += [f"| {m['path']} | {m['non_blank']} | {m['lines']} |" for m in sel]
    out += ["", "## Package totals", "", "| package | modules | non-blank | lines |"]
    out += ["|---|---:|---:|---:|"]
    out += [
        f"| {p['package']} | {p['modules']} | {p['non_blank']} | {p['lines']} |"
        for p in report["packages"]
    ]
    dup = report["duplicate_code"]
    if dup is not None:
        out += ["", "## Repeated code (pylint duplicate-code)", ""]
        out.append(
            f"{dup['messages']} R0801 messages, {dup['duplicated_lines']} duplicated lines "
            f"({dup['pylint']}, min-similarity-lines {dup['min_similarity_lines']})."
        )
        if dup["list"]:
            out += ["", "| lines | places |", "|---:|---|"]
            out += [f"| {d['lines']} | {', '.join(d['places'])} |" for d in dup["list"]]
    return "\n".join(out) + "\n"


def compare(before: dict, now: dict) -> str:
    """A Markdown before/after table of two reports' headline numbers."""

    def row(name: str, get) -> str:
        return f"| {name} | {get(before)} | {get(now)} |"

    def top(key: str, n: str):
        return lambda r: f"{r[key][0][n]} (`{r[key][0].get('callee') or r[key][0]['name']}`)"

    def lines(pkg: str):
        return lambda r: next((p["non_blank"] for p in r["packages"] if p["package"] == pkg), "–")

    out = [
        f"| measure | before (`{before['commit'][:7]}`) | now (`{now['commit'][:7]}`) |",
        "|---|---|---|",
        row("widest call [arguments]", top("widest_calls", "n_args")),
        row("longest function [lines]", top("longest_functions", "n_lines")),
    ]
    out += [
        row(f"places of {text.split(',')[0]}", lambda r, eq=eq: r["equations"]["counts"][eq])
        for eq, text in EQUATIONS.items()
    ]
    pkgs = sorted({p["package"] for r in (before, now) for p in r["packages"]})
    out += [row(f"non-blank lines of `{pkg}`", lines(pkg)) for pkg in pkgs]

    def dup(r: dict) -> str:
        d = r.get("duplicate_code")
        return f"{d['duplicated_lines']} lines, {d['messages']} messages" if d else "–"

    out.append(row("pylint duplicate-code", dup))
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("folders", nargs="*", default=list(DEFAULT_ROOTS), help="source roots")
    p.add_argument("--root", type=Path, default=Path.cwd(), help="the checkout [cwd]")
    p.add_argument("--json", type=Path, help="also write the report as JSON here")
    p.add_argument("--top", type=int, default=5, help="rows of the call and function tables")
    p.add_argument("--modules-of", default=DEFAULT_MODULES_OF, help="folder of the module table")
    p.add_argument("--min-similarity-lines", type=int, default=4, help="pylint's option")
    p.add_argument("--no-pylint", action="store_true", help="skip the duplicate-code check")
    p.add_argument("--compare", type=Path, help="also print a before/after table against this JSON")
    args = p.parse_args(argv)
    root = args.root.resolve()
    report = measure(root, args.folders, not args.no_pylint, args.min_similarity_lines)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=1) + "\n")
    sys.stdout.write(markdown(report, args.top, args.modules_of))
    if args.compare:
        sys.stdout.write("\n" + compare(json.loads(args.compare.read_text()), report))


if __name__ == "__main__":
    main()
