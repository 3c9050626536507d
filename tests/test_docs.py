"""The documentation stays true to the repository: links resolve, anchors exist, named functions exist.

Checks README.md and every docs/*.md:

- every relative Markdown link (``[text](path)``, ``![alt](path)``, ``(#anchor)``) points to a file
  inside the repository that exists, and a ``#anchor`` names a heading of the target file (GitHub's
  heading slugs);
- every dotted name ``rcmdp_lp.x.y`` / ``rcmdp_pg.x.y`` written in an inline code span resolves to a
  module, class, function or attribute (dataclass fields count);
- neither cites the design notes that users do not have (``NOTES.md``, "NOTES section");
- every ```python example in docs/*.md runs and its assertions hold;
- every inline call of a public function (``rcmdp_lp.f(...)``, ``rcmdp_pg.f(...)`` or a bare name in
  ``__all__``) names only parameters the code has; one written as a signature (with ``*``) lists the
  positional parameters by their names in order, puts exactly the keyword-only ones after ``*``, and
  gives the code's defaults where it gives a literal.

The checker itself is tested on small documents with known defects, so a checker that accepted
everything would fail here.
"""

from __future__ import annotations

import dataclasses
import importlib
import re
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = sorted((ROOT / "docs").glob("*.md"))
FILES = [ROOT / "README.md", *DOCS]

_FENCE = re.compile(r"^(```|~~~).*?^\1[^\n]*$", re.S | re.M)
_CODE = re.compile(r"(`+)(.+?)\1", re.S)
_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
_HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$", re.M)
_NAME = re.compile(r"\b(rcmdp_(?:lp|pg)(?:\.[A-Za-z_]\w*)+)")


def _strip_fences(text: str) -> str:
    return _FENCE.sub("", text)


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lowercase, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link in a heading keeps its text
    text = text.strip().lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(text: str) -> set[str]:
    """Every heading anchor of a Markdown text (duplicates get -1, -2, ... as on GitHub)."""
    seen: dict[str, int] = {}
    out: set[str] = set()
    for m in _HEADING.finditer(_strip_fences(text)):
        base = slug(m.group(2))
        n = seen.get(base, 0)
        out.add(base if n == 0 else f"{base}-{n}")
        seen[base] = n + 1
    return out


def links(text: str) -> list[str]:
    """Link targets outside code blocks and code spans."""
    body = _CODE.sub("", _strip_fences(text))
    return [m.group(1) for m in _LINK.finditer(body)]


def code_names(text: str) -> list[str]:
    """Dotted ``rcmdp_lp.`` / ``rcmdp_pg.`` names inside inline code spans (not fenced blocks)."""
    names: list[str] = []
    for m in _CODE.finditer(_strip_fences(text)):
        names += _NAME.findall(m.group(2))
    return names


def link_problems(md: Path, root: Path = ROOT) -> list[str]:
    """One line per broken relative link of the file ``md``."""
    problems = []
    text = md.read_text(encoding="utf-8")
    for target in links(text):
        if re.match(r"^[a-zA-Z][a-zA-Z0-9+.-]*:", target):  # http:, https:, mailto:
            continue
        path_part, _, anchor = target.partition("#")
        dest = md if not path_part else (md.parent / path_part)
        try:
            dest.resolve().relative_to(root.resolve())
        except ValueError:
            problems.append(f"{md.name}: {target!r} points outside the repository")
            continue
        if not dest.exists():
            problems.append(f"{md.name}: {target!r} does not exist")
            continue
        if anchor:
            if dest.suffix.lower() != ".md" or dest.is_dir():
                problems.append(f"{md.name}: {target!r} has an anchor into a non-Markdown file")
            elif anchor not in anchors(dest.read_text(encoding="utf-8")):
                problems.append(f"{md.name}: {target!r}: no heading with anchor #{anchor} in {dest.name}")
    return problems


def resolves(name: str) -> bool:
    """True when the dotted name is a module, or an attribute chain of one (dataclass fields count)."""
    parts = name.split(".")
    obj = None
    i = len(parts)
    while i > 0:
        try:
            obj = importlib.import_module(".".join(parts[:i]))
            break
        except ImportError:
            i -= 1
    if obj is None:
        return False
    for attr in parts[i:]:
        if hasattr(obj, attr):
            obj = getattr(obj, attr)
        elif isinstance(obj, type) and dataclasses.is_dataclass(obj) and attr in {f.name for f in dataclasses.fields(obj)}:
            return attr == parts[-1]  # a field: nothing to resolve below it
        else:
            return False
    return True


_PYBLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)
EXAMPLES = [(md, i, m.group(1)) for md in DOCS for i, m in enumerate(_PYBLOCK.finditer(md.read_text(encoding="utf-8")))]


# ---------------------------------------------------------------------------
def test_the_docs_folder_has_the_promised_pages():
    names = {p.name for p in DOCS}
    for page in ("README.md", "conventions.md", "sets.md", "evaluation.md", "certificates.md", "reference.md",
                 "policy_gradient.md", "file_formats.md", "cli.md", "domains.md"):
        assert page in names, f"docs/{page} is missing"


@pytest.mark.parametrize("md", FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve_inside_the_repository(md):
    assert link_problems(md) == []


@pytest.mark.parametrize("md", FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_named_functions_exist(md):
    names = code_names(md.read_text(encoding="utf-8"))
    missing = sorted({n for n in names if not resolves(n)})
    assert missing == [], f"{md.name} names objects that do not exist: {missing}"


@pytest.mark.parametrize("md", FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_citation_of_the_design_notes(md):
    text = md.read_text(encoding="utf-8")
    for pattern in ("NOTES.md", "NOTES section", "../shared"):
        assert pattern not in text, f"{md.name} cites {pattern!r}, which users do not have"


@pytest.mark.parametrize("md, i, code", EXAMPLES, ids=[f"{md.name}[{i}]" for md, i, _ in EXAMPLES])
def test_python_examples_in_the_docs_run(md, i, code):
    """Every ```python block of docs/*.md runs; each asserts what the text around it claims."""
    assert "assert " in code, f"{md.name} example {i} checks nothing"
    exec(compile(code, f"{md.name}[{i}]", "exec"), {})


def test_docs_have_examples():
    assert {md.name for md, _, _ in EXAMPLES} >= {"sets.md", "evaluation.md", "certificates.md", "policy_gradient.md"}


def test_every_docs_page_is_linked_from_the_index():
    index = ROOT / "docs" / "README.md"
    targets = {t.partition("#")[0] for t in links(index.read_text(encoding="utf-8"))}
    unlinked = sorted(p.name for p in DOCS if p.name != "README.md" and p.name not in targets)
    assert unlinked == []


def test_readme_points_to_the_docs():
    assert any(t.startswith("docs/") for t in links((ROOT / "README.md").read_text(encoding="utf-8")))


# ---------------------------------------------------------------------------
# the checker finds what it should (a checker that accepts everything fails here)
# ---------------------------------------------------------------------------
def test_checker_flags_broken_links_and_anchors(tmp_path):
    root = tmp_path / "repo"
    (root / "docs").mkdir(parents=True)
    (root / "docs" / "b.md").write_text("# Title\n\n## The L1 dual: `alpha` free\n\n## Twice\n\n## Twice\n")
    (root / "docs" / "a.md").write_text(
        "See [ok](b.md#the-l1-dual-alpha-free), [dup](b.md#twice-1), [self](#here) and\n"
        "[web](https://example.org/x#y), `[not a link](nowhere.md)`.\n\n# Here\n\n"
        "Bad: [out](../../shared/NOTES.md), [gone](c.md), [anchor](b.md#nope), [img](b.md#twice-2).\n\n"
        "```\n[fenced](also_nowhere.md)\n```\n"
    )
    problems = link_problems(root / "docs" / "a.md", root)
    assert len(problems) == 4, problems
    assert any("outside the repository" in p for p in problems)
    assert any("'c.md' does not exist" in p for p in problems)
    assert any("#nope" in p for p in problems) and any("#twice-2" in p for p in problems)


def test_slugs_follow_github():
    assert slug("Adversary policy iteration") == "adversary-policy-iteration"
    assert slug("The radius from data: Hoeffding and the paper's delta") == "the-radius-from-data-hoeffding-and-the-papers-delta"
    assert slug("`verify`: what it re-derives") == "verify-what-it-re-derives"
    assert slug("Batches of rows: the layout `r = s*A + a`") == "batches-of-rows-the-layout-r--sa--a"


def test_checker_resolves_names():
    assert resolves("rcmdp_lp.certify") and resolves("rcmdp_lp.domains.inventory")
    assert resolves("rcmdp_lp.Certificate.to_json") and resolves("rcmdp_lp.RobustEvaluation.error_bound")
    assert resolves("rcmdp_pg.PGConfig") and resolves("rcmdp_lp._evaluate.worst_kernel")
    assert not resolves("rcmdp_lp.certfy") and not resolves("rcmdp_lp.domains.nowhere")
    assert not resolves("rcmdp_lp.RobustEvaluation.no_such_field")
    assert code_names("use `rcmdp_lp.certify(model, pi)` and `x = rcmdp_pg.train`; not rcmdp_lp.bare\n"
                      "```\nrcmdp_lp.fenced\n```\n") == ["rcmdp_lp.certify", "rcmdp_pg.train"]


def test_package_sources_cite_docs_not_the_design_notes():
    """Docstrings point at docs/ (shipped), never at the team's NOTES.md (not in a user's clone)."""
    import re

    bad = []
    for py in sorted(list((ROOT / "rcmdp_lp").rglob("*.py")) + list((ROOT / "rcmdp_pg").rglob("*.py"))
                     + list((ROOT / "validation").glob("*.py"))):
        for i, line in enumerate(py.read_text(encoding="utf-8").splitlines(), 1):
            if re.search(r"NOTES(\.md|\s+sections?\b)|\.\./shared", line):
                bad.append(f"{py.relative_to(ROOT)}:{i}")
    assert bad == [], f"cite docs/ instead: {bad[:10]}"


# ---------------------------------------------------------------------------
# signatures written in the docs

_CALL = re.compile(r"^((?:rcmdp_(?:lp|pg)\.)?[A-Za-z_][\w.]*)\((.*)\)$", re.S)


def _split_args(text: str) -> list[str]:
    out, depth, cur = [], 0, ""
    for ch in text:
        depth += ch in "([{"
        depth -= ch in ")]}"
        if ch == "," and depth == 0:
            out.append(cur.strip())
            cur = ""
        else:
            cur += ch
    return out + ([cur.strip()] if cur.strip() else [])


def _callable_named(name: str) -> Any:
    import rcmdp_lp
    import rcmdp_pg

    parts = name.split(".")
    if parts[0] in ("rcmdp_lp", "rcmdp_pg"):
        obj: Any = {"rcmdp_lp": rcmdp_lp, "rcmdp_pg": rcmdp_pg}[parts[0]]
        parts = parts[1:]
    else:
        obj = next((mod for mod in (rcmdp_lp, rcmdp_pg) if parts[0] in getattr(mod, "__all__", ())), None)
        if obj is None:
            return None
    for p in parts:
        if not hasattr(obj, p):
            return None
        obj = getattr(obj, p)
    return obj if callable(obj) else None


def signature_problems(text: str, where: str) -> list[str]:
    """One line per inline call or signature of a public function that the code contradicts."""
    import ast
    import inspect

    out = []
    for m in _CODE.finditer(_strip_fences(text)):
        span = m.group(2).strip()
        c = _CALL.match(span)
        f = _callable_named(c.group(1)) if c else None
        if f is None:
            continue
        try:
            params = inspect.signature(f).parameters
        except (TypeError, ValueError):
            continue
        if any(p.kind == p.VAR_KEYWORD for p in params.values()):
            continue
        sig = f"{c.group(1)}{inspect.signature(f)}"
        args = _split_args(c.group(2).replace("\\|", "|"))
        written_as_signature, after_star = "*" in args, False
        pos = [p.name for p in params.values() if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
        i = 0
        for a in args:
            if a == "*":
                after_star = True
                continue
            if a.startswith("**") or a == "...":
                continue
            if "=" in a:
                k, v = (x.strip() for x in a.split("=", 1))
                if not k.isidentifier():
                    continue
                if k not in params:
                    out.append(f"{where}: `{span}`: no parameter {k!r} in {sig}")
                elif written_as_signature and after_star != (params[k].kind == params[k].KEYWORD_ONLY):
                    out.append(f"{where}: `{span}`: {k!r} is {'not ' if after_star else ''}keyword-only in {sig}")
                elif written_as_signature:
                    try:
                        lit = ast.literal_eval(v)
                    except (ValueError, SyntaxError):
                        continue
                    d = params[k].default
                    if lit is not Ellipsis and d is not inspect.Parameter.empty and d != lit:
                        out.append(f"{where}: `{span}`: the default of {k!r} is {d!r} in {sig}")
                continue
            if written_as_signature and a.isidentifier():
                if after_star and (a not in params or params[a].kind != params[a].KEYWORD_ONLY):
                    out.append(f"{where}: `{span}`: {a!r} after * is not a keyword-only parameter of {sig}")
                elif not after_star and (i >= len(pos) or pos[i] != a):
                    out.append(f"{where}: `{span}`: positional parameter {i} is "
                               f"{pos[i] if i < len(pos) else None!r} in {sig}")
            i += 1
    return out


@pytest.mark.parametrize("md", FILES, ids=lambda p: p.name)
def test_signatures_in_the_docs_are_the_codes(md):
    assert signature_problems(md.read_text(encoding="utf-8"), md.name) == []


def test_signature_checker_flags_known_defects():
    """Regression (new-user review): docs/optimality.md gave ``regression_check(model, result_or_policy, ...)``
    and the README a ``worst_case`` without its ``policy``; each defect below must be reported."""
    bad = {
        "`rcmdp_pg.regression_check(model, result_or_policy, reference, *, gap=0.01, stat_tol=1e-6)`": "positional",
        "`worst_case(nominal, values, ambiguity, *, methd=\"fast\")`": "no parameter 'methd'",
        "`rcmdp_lp.certify(model, policy, *, which=\"cost\")`": "the default of 'which'",
        "`rcmdp_pg.regression_check(model, result, reference, gap=0.01, *, stat_tol=1e-6)`": "'gap' is keyword-only in",
        "`robust_evaluate(model, policy, nope=3)`": "no parameter 'nope'",
    }
    for span, why in bad.items():
        got = signature_problems(span, "T")
        assert len(got) == 1 and why in got[0], (span, got)
    good = "`rcmdp_pg.regression_check(model, result, reference, *, gap=0.01, stat_tol=1e-6)` `robust_evaluate(m, pi)`"
    assert signature_problems(good, "T") == []
