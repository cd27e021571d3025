"""The README and docs/ as a reader meets them: short README, links that resolve, the
generated parameter reference equal to its generator's output, no references to issues
or to documents outside the repository."""
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").glob("*.md"))
MARKDOWN = [README, *DOCS]
CLI = [sys.executable, "-m", "vi_planner.tools.cli"]

# [text](target) and ![alt](target); reference-style links are not used in this repository.
_LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
_FENCE = re.compile(r"^```.*?^```", re.DOTALL | re.MULTILINE)


def _links(path: Path) -> list[str]:
    text = _FENCE.sub("", path.read_text())  # code blocks hold shell and Python, not links
    return _LINK.findall(text)


def _anchors(path: Path) -> set[str]:
    """GitHub's heading anchors: lower case, punctuation dropped, spaces to hyphens."""
    text = _FENCE.sub("", path.read_text())
    out = set()
    for heading in re.findall(r"^#{1,6}\s+(.+?)\s*#*\s*$", text, re.MULTILINE):
        slug = re.sub(r"[^\w\- ]", "", heading.strip().lower().replace("`", ""))
        out.add(slug.replace(" ", "-"))
    return out


def _cli(*args):
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=120, cwd=ROOT, check=False)


def test_readme_is_at_most_10_kb():
    size = len(README.read_bytes())
    assert size <= 10_000, f"README.md is {size} bytes; move detail to docs/ (limit 10 000)"


def test_readme_opens_with_the_two_fresh_machine_commands():
    first_block = re.search(r"^```bash\n(.*?)^```", README.read_text(), re.DOTALL | re.MULTILINE).group(1)
    commands = [line.split("#")[0].strip() for line in first_block.splitlines()]
    assert commands == ["bash scripts/demo.sh", "bash scripts/test.sh"]
    for script in ("demo.sh", "test.sh"):
        assert (ROOT / "scripts" / script).is_file()


@pytest.mark.parametrize("doc", MARKDOWN, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_point_at_files_that_exist(doc):
    broken = []
    for target in _links(doc):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
            continue
        file_part, _, anchor = target.partition("#")
        dest = (doc.parent / file_part).resolve() if file_part else doc
        if not dest.exists():
            broken.append(f"{target} (no file {dest.relative_to(ROOT) if ROOT in dest.parents else dest})")
        elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
            broken.append(f"{target} (no heading #{anchor} in {dest.relative_to(ROOT)})")
    assert not broken, f"{doc.relative_to(ROOT)}: broken links: {broken}"


def test_the_link_checker_sees_links_and_breaks(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("# A title\n[ok](page.md#a-title) [gone](missing.md) ![fig](x.png) "
                    "[web](https://example.com)\n```bash\n[not](a-link.md)\n```\n")
    assert _links(page) == ["page.md#a-title", "missing.md", "x.png", "https://example.com"]
    assert "a-title" in _anchors(page)


@pytest.mark.parametrize("doc", MARKDOWN, ids=lambda p: str(p.relative_to(ROOT)))
def test_docs_cite_no_issue_numbers_or_outside_documents(doc):
    text = doc.read_text()
    found = re.findall(r"\bissue\s*#?\d+|#\d+\b(?!\.)|math[- ]notes|ros-notes", text, re.IGNORECASE)
    assert not found, f"{doc.relative_to(ROOT)}: {found}"


def test_parameters_doc_is_the_generated_table():
    out = _cli("params", "--markdown")
    assert out.returncode == 0, out.stderr
    doc = (ROOT / "docs" / "parameters.md").read_text()
    assert doc == out.stdout, (
        "docs/parameters.md is not the output of `vi-planner params --markdown`; regenerate with\n"
        "    python -m vi_planner.tools.cli params --markdown > docs/parameters.md"
    )


def test_parameters_doc_lists_every_parameter_once():
    from vi_planner.ros.params import PARAMETERS

    rows = re.findall(r"^\| `([^`]+)` \|", (ROOT / "docs" / "parameters.md").read_text(), re.MULTILINE)
    assert rows == [p.name for p in PARAMETERS]


def test_config_yaml_is_the_generated_file():
    out = _cli("params", "--yaml")
    assert out.returncode == 0, out.stderr
    assert (ROOT / "config" / "planner.yaml").read_text() == out.stdout, (
        "config/planner.yaml is not the output of `vi-planner params --yaml`; regenerate with\n"
        "    python -m vi_planner.tools.cli params --yaml > config/planner.yaml"
    )


def test_params_markdown_is_the_default_and_bad_flags_are_one_line_exit_2():
    assert _cli("params").stdout == _cli("params", "--markdown").stdout
    out = _cli("params", "--html")
    assert out.returncode == 2 and out.stdout == ""
    assert out.stderr.count("\n") == 1 and "--markdown or --yaml" in out.stderr and "--html" in out.stderr


def test_readme_parameters_are_real_with_their_defaults():
    from vi_planner.ros.params import SPECS

    section = README.read_text().split("## Parameters", 1)[1].split("\n## ", 1)[0]
    rows = re.findall(r"^\| `([^`]+)` \| `([^`]+)` \|", section, re.MULTILINE)
    assert len(rows) == 5
    for name, default in rows:
        assert name in SPECS, f"README names unknown parameter {name}"
        assert default == str(SPECS[name].default), f"README default of {name}: {default}"
