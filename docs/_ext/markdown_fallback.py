"""Show Markdown pages as preformatted text when myst-parser is not installed.

``conf.py`` loads this extension only if ``import myst_parser`` fails, so a bare
``pip install -e ".[docs]"`` still builds every page without a warning. The page keeps its
first ``#`` heading as its title (so it has a place in the table of contents); the rest is
shown verbatim. Install myst-parser to get it rendered.
"""

from __future__ import annotations

from docutils import nodes
from docutils.parsers import Parser


class MarkdownAsText(Parser):
    """A docutils parser for ``.md`` sources: one section, the heading as title, the body verbatim."""

    supported = ("markdown", "md")

    def parse(self, inputstring: str, document: nodes.document) -> None:
        self.setup_parse(inputstring, document)
        lines = inputstring.splitlines()
        title, body = "Untitled", lines
        for i, line in enumerate(lines):
            if line.startswith("#"):
                title, body = line.lstrip("#").strip() or title, lines[:i] + lines[i + 1:]
                break
        section = nodes.section(ids=[nodes.make_id(title)], names=[nodes.fully_normalize_name(title)])
        section += nodes.title(title, title)
        section += nodes.paragraph(text="(Rendered as plain text: install myst-parser to see this page formatted.)")
        text = "\n".join(body).strip("\n")
        section += nodes.literal_block(text, text)
        document += section
        self.finish_parse()


def setup(app):
    app.add_source_suffix(".md", "markdown", override=True)
    app.add_source_parser(MarkdownAsText)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
