"""The README stays true to the code: its scene reference lists every key with its
default, and its test command is the one CI runs."""
from __future__ import annotations

from asph.scene import SCHEMA, reference_markdown

from conftest import ROOT


def test_readme_scene_reference_is_current() -> None:
    readme = (ROOT / "README.md").read_text()
    assert reference_markdown() in readme, "run tools/update_readme.py"
    for group, keys in SCHEMA.items():
        for key in keys:
            assert f"| `{key}` |" in readme, f"&{group} {key} is missing from the README"


def test_ci_runs_the_readme_commands() -> None:
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    assert "bash tools/install.sh" in readme and "bash tools/install.sh" in ci
    assert "bash tools/test.sh" in readme and "bash tools/test.sh" in ci


# ----------------------------------------------------------------------------- citations
# Code, tests, docs and scenes cite the physics specification as "PHYSICS.md §N(.M)" (also
# "PHYSICS §N", "PHYSICS.md N.M", "PHYSICS.md sections 5.1-5.3 and 6", and a bare "§N" where
# the file has already named it) and the design notes as "DESIGN.md".  Both live in docs/;
# every cited section must be a heading there, or the citation points nowhere.
import re  # noqa: E402
from pathlib import Path  # noqa: E402

SPEC = ROOT / "docs" / "PHYSICS.md"
DESIGN = ROOT / "docs" / "DESIGN.md"
CITING = [ROOT / "README.md"] + [ROOT / d for d in ("src", "tests", "docs", "runs", "tools")]
SUFFIXES = {".py", ".f90", ".in", ".md", ".nml", ".sh", ".build", ".toml", ".txt"}
NUMBER = r"\d+(?:\.\d+)?"
# "PHYSICS.md §2.2-2.5", "PHYSICS §6.2", "`PHYSICS.md` §2", "PHYSICS.md 1.3-1.4",
# "PHYSICS.md sections 5.1-5.3 and 6", "PHYSICS.md §5.2, §5.5", "PHYSICS.md §1.3 and §9"
EXPLICIT = re.compile(r"PHYSICS(?:\.md)?`?[ \t]*(?:§|sections?\s+)?\s*"
                      rf"({NUMBER}(?:\s*(?:[-–,/]|and)\s*§?\s*{NUMBER})*)")
BARE = re.compile(rf"§\s*({NUMBER}(?:\s*[-–]\s*{NUMBER})?)")


def citing_files() -> list[Path]:
    files = []
    for base in CITING:
        paths = [base] if base.is_file() else sorted(base.rglob("*"))
        files += [p for p in paths if p.is_file() and p.suffix in SUFFIXES and "data" not in p.parts
                  and p != Path(__file__).resolve()]      # this file's examples are not citations
    return files


def spec_sections() -> set[str]:
    return set(re.findall(rf"^#{{2,4}}\s+({NUMBER})\.?\s", SPEC.read_text(), flags=re.M))


def cited_sections() -> dict[str, list[str]]:
    """Section number -> where it is cited (file:line)."""
    cited: dict[str, list[str]] = {}

    def add(numbers: str, path: Path, text: str, pos: int) -> None:
        where = f"{path.relative_to(ROOT)}:{text.count(chr(10), 0, pos) + 1}"
        for number in re.findall(NUMBER, numbers):
            cited.setdefault(number, []).append(where)

    for path in citing_files():
        text = path.read_text(errors="replace")
        for match in EXPLICIT.finditer(text):
            add(match.group(1), path, text, match.start())
        offset = 0
        for line in text.splitlines(keepends=True):
            if "Toro" not in line:                   # Toro's book numbers its sections too
                for match in BARE.finditer(line):
                    add(match.group(1), path, text, offset + match.start())
            offset += len(line)
    return cited


def test_the_specification_lives_in_the_repository() -> None:
    assert SPEC.is_file() and DESIGN.is_file()
    sections = spec_sections()
    # the numbering the code was written against: §0-§12 with their subsections
    assert {str(k) for k in range(13)} <= sections
    assert {"1.6", "2.5", "3.6", "4.1", "5.5", "6.4", "8.4", "9.5"} <= sections
    readme = (ROOT / "README.md").read_text()
    assert "docs/PHYSICS.md" in readme and "docs/DESIGN.md" in readme


def test_every_physics_citation_resolves() -> None:
    cited = cited_sections()
    assert len(cited) > 40 and sum(map(len, cited.values())) > 130   # the scan finds them
    missing = {n: where for n, where in cited.items() if n not in spec_sections()}
    assert not missing, f"cited but not a heading of docs/PHYSICS.md: {missing}"


def test_the_citation_scan_would_see_a_missing_section(tmp_path: Path) -> None:
    text = "x  ! PHYSICS.md §3.3, §42.1 and PHYSICS 1.4-1.9; sections 5.1-5.3 and 6; bare §77\n"
    found = [n for m in EXPLICIT.finditer(text) for n in re.findall(NUMBER, m.group(1))]
    found += [n for m in BARE.finditer(text) for n in re.findall(NUMBER, m.group(1))]
    assert {"3.3", "42.1", "1.4", "1.9", "77"} <= set(found)
    assert not {"42.1", "1.9", "77"} <= spec_sections()


def test_every_design_citation_resolves() -> None:
    design = DESIGN.read_text()
    headings = set(re.findall(r"^#{2,4}\s+(.+?)\s*$", design, flags=re.M))
    numbered = {h.split()[0].rstrip(".") for h in headings}
    quotes, count = [], 0
    for path in citing_files():
        text = path.read_text(errors="replace")
        count += text.count("DESIGN.md")
        # 'DESIGN.md: "simulate only what ..."' quotes the page; 'DESIGN.md §N' names a section
        quotes += [(path, q) for q in re.findall(r'DESIGN\.md[:,]\s*"([^"]+?)[",]', text)]
        for number in re.findall(rf"DESIGN\.md\s*§\s*({NUMBER})", text):
            assert number in numbered, f"{path}: DESIGN.md §{number} is not a heading"
    assert count > 3
    flat = " ".join(design.split()).lower()
    for path, quote in quotes:
        assert " ".join(quote.split()).lower() in flat, f"{path}: DESIGN.md does not say '{quote}'"
    assert any("Where the structure stands" in h for h in headings)
