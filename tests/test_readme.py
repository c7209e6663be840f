"""The README's Python examples run as written (they are part of what it promises)."""

import pathlib
import re

import pytest

README = pathlib.Path(__file__).resolve().parents[1] / "README.md"
BLOCKS = re.findall(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), flags=re.S)


def test_readme_has_examples():
    assert len(BLOCKS) >= 4


@pytest.mark.parametrize("k", range(len(BLOCKS)))
def test_readme_example_runs(k, monkeypatch, tmp_path):
    code = BLOCKS[k]
    # Shorten the long loops of the examples; the code paths stay the same.
    code = code.replace("vector_env(1024, max_cycles=3000)", "vector_env(4, max_cycles=30)")
    code = code.replace("range(3000)", "range(30)")
    code = code.replace(
        'render_mode="rgb_array", dt=0.4, max_cycles=100',
        'render_mode="rgb_array", dt=0.4, max_cycles=3',
    )
    # Run in a scratch folder (examples may write files); repository paths stay readable.
    code = code.replace('"checkpoints/', '"' + str(README.parent / "checkpoints") + "/")
    monkeypatch.chdir(tmp_path)
    exec(compile(code, f"README.md example {k}", "exec"), {"__name__": "readme"})


def test_readme_shows_the_current_benchmark():
    """The README's results block is the committed results/benchmark.md (deterministic content:
    the wall time of a run is in timing.json, not in benchmark.md)."""
    text = README.read_text(encoding="utf-8")
    block = text.split("<!-- results:start -->\n", 1)[1].split("\n<!-- results:end -->", 1)[0]
    results = (README.parent / "results" / "benchmark.md").read_text(encoding="utf-8")
    assert block.strip() == results.split("\n", 1)[1].strip()
    assert "wall time:" not in results.lower()


def test_readme_links_resolve_inside_the_clone():
    """Every relative link and image of the README points at a file of the repository."""
    text = README.read_text(encoding="utf-8")
    targets = re.findall(r"\]\(([^)\s]+)\)", text)
    local = [t.split("#")[0] for t in targets if not re.match(r"[a-z]+://|#|mailto:", t)]
    assert local, "no relative links found"
    missing = [t for t in local if not (README.parent / t).exists()]
    assert not missing
    assert "../" not in text


def test_readme_performance_table_is_the_written_bench_report():
    """The README's performance table is results/bench.json as ``--markdown`` renders it."""
    import json

    from posc_env.bench import markdown

    report = json.loads((README.parent / "results" / "bench.json").read_text(encoding="utf-8"))
    table = markdown(report["results"])
    assert table in README.read_text(encoding="utf-8")
    commit = report["machine"]["git_commit"][:7]
    assert f"Commit {commit}" in README.read_text(encoding="utf-8")


def test_readme_layout_lists_every_module():
    """The Layout section names every module of the package, and only existing ones."""
    text = README.read_text(encoding="utf-8")
    section = text.split("## Layout\n", 1)[1].split("```", 2)[1]
    package = README.parent / "posc_env"
    listed = set(re.findall(r"^  ([\w/]+\.py)\b", section, flags=re.M))
    present = {p.relative_to(package).as_posix() for p in package.rglob("*.py")}
    assert sorted(present - listed) == [], "modules missing from the README's Layout"
    assert sorted(listed - present) == [], "the README's Layout names modules that do not exist"
