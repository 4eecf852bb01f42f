"""docs/MODEL.md is the model's source of truth: every "MODEL.md s.N" citation in the code,
the scripts, the tests and the README names a section that exists there."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MODEL = ROOT / "docs" / "MODEL.md"
CITED_IN = ["granular_env", "agents", "scripts", "tests", "README.md"]
# "MODEL.md s.4", "MODEL.md s.1/s.6", "MODEL.md s.2.1"
CITATION = re.compile(r"MODEL\.md s\.(\d+(?:\.\d+)?)((?:/s\.\d+(?:\.\d+)?)*)")
HEADING = re.compile(r"^#{2,3} (\d+(?:\.\d+)?)\.? ", re.MULTILINE)


def sections() -> set[str]:
    return set(HEADING.findall(MODEL.read_text(encoding="utf-8")))


def citations() -> list[tuple[str, str]]:
    """(file, section) for every citation."""
    found = []
    for name in CITED_IN:
        path = ROOT / name
        files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.suffix in (".py", ".md"))
        for file in files:
            for match in CITATION.finditer(file.read_text(encoding="utf-8")):
                cited = [match.group(1)] + re.findall(r"s\.(\d+(?:\.\d+)?)", match.group(2))
                found += [(str(file.relative_to(ROOT)), section) for section in cited]
    return found


def test_the_model_has_its_numbered_sections():
    assert {"1", "2", "2.1", "2.2", "3", "4", "5", "6", "7", "8"} <= sections()


def test_every_model_citation_names_a_section_that_exists():
    found = citations()
    assert len(found) >= 10  # the code does cite it: a broken pattern would find nothing
    missing = [f"{file}: s.{section}" for file, section in found if section not in sections()]
    assert not missing, "citations of sections docs/MODEL.md lacks:\n" + "\n".join(missing)


def test_the_citation_pattern_reads_every_form_the_code_uses():
    text = "MODEL.md s.4, item 5; MODEL.md s.1/s.6; (MODEL.md s.2.1)"
    numbers = [m.group(1) for m in CITATION.finditer(text)]
    assert numbers == ["4", "1", "2.1"]
    assert CITATION.search("MODEL.md s.1/s.6").group(2) == "/s.6"


def test_the_readme_links_the_model():
    assert "](docs/MODEL.md)" in (ROOT / "README.md").read_text(encoding="utf-8")
