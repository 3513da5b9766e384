"""The report's writers: REPORT.md collected section by section, REPORT.html the same
Markdown rendered, and the Markdown / CSV / LaTeX files of a table without seed statistics.

Every section module writes through :class:`Report` and :func:`write_simple`, so the
report's layout and file formats live in one place.
"""

from __future__ import annotations

import html
from pathlib import Path

import _writers
import pandas as pd
from _writers import markdown_table

#: The HTML report's stylesheet: bordered tables, figures at their own width at most.
REPORT_CSS = """
body { font-family: system-ui, sans-serif; max-width: 1200px; margin: 2em auto;
       padding: 0 1em; line-height: 1.45; color: #222; }
h1, h2, h3 { line-height: 1.2; }
h2 { border-bottom: 1px solid #ccc; padding-bottom: .2em; margin-top: 2em; }
table { border-collapse: collapse; margin: 1em 0; font-size: 0.9em; }
th, td { border: 1px solid #999; padding: .25em .6em; text-align: left; }
th { background: #eee; }
tr:nth-child(even) td { background: #fafafa; }
code { background: #f3f3f3; padding: 0 .2em; border-radius: 3px; }
img { max-width: 100%; height: auto; display: block; margin: 1em 0 .3em; }
"""


def markdown_to_html(md: str, title: str) -> str:
    """A standalone HTML page of a Markdown text (Python-Markdown, ``tables`` extension)."""
    import markdown

    body = markdown.markdown(md, extensions=["tables"], output_format="html")
    return (
        f"<!doctype html>\n<html><head><meta charset='utf-8'><title>{html.escape(title)}"
        f"</title>\n<style>{REPORT_CSS}</style></head>\n<body>\n{body}\n</body></html>\n"
    )


class Report:
    """Collects the sections of REPORT.md; REPORT.html is the same Markdown rendered."""

    title = "SwiftTrack thesis tables"

    def __init__(self, out: Path):
        self.out = out
        self.md: list[str] = []

    def heading(self, text: str, level: int = 2) -> None:
        self.md.append("#" * level + " " + text + "\n")

    def para(self, text: str) -> None:
        self.md.append(text + "\n")

    def table(self, header: list[str], body: list[list[str]]) -> None:
        self.md.append(markdown_table(header, body) + "\n")

    def image(self, path: Path, caption: str) -> None:
        rel = path.relative_to(self.out).as_posix()
        self.md.append(f"![{caption}]({rel})\n\n*{caption}*\n")

    def write(self) -> Path:
        path = self.out / "REPORT.md"
        text = "\n".join(self.md)
        path.write_text(text)
        (self.out / "REPORT.html").write_text(markdown_to_html(text, self.title))
        return path


def write_simple(out: Path, name: str, header, body, caption: str, csv: pd.DataFrame) -> None:
    """Markdown, CSV and LaTeX files of a non-metric table."""
    (out / f"{name}.md").write_text(f"{caption}\n\n{markdown_table(header, body)}\n")
    csv.to_csv(out / f"{name}.csv", index=False)
    (out / f"{name}.tex").write_text(_writers.simple_latex(header, body, caption))
