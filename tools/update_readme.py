"""Regenerate the README's scene reference from asph.scene.SCHEMA (run after changing it):

    .venv/bin/python tools/update_readme.py
"""
from __future__ import annotations

import re
from pathlib import Path

from asph.scene import reference_markdown

README = Path(__file__).resolve().parents[1] / "README.md"
START, END = "<!-- scene-reference:start -->\n", "<!-- scene-reference:end -->\n"


def main() -> None:
    text = README.read_text()
    pattern = re.compile(re.escape(START) + ".*?" + re.escape(END), re.S)
    if not pattern.search(text):
        raise SystemExit("README.md has no scene-reference markers")
    README.write_text(pattern.sub(lambda _: START + reference_markdown() + END, text))


if __name__ == "__main__":
    main()
