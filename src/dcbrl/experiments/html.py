"""``report.html`` beside ``report.md``: the same text, tables and figures in one page that opens
in a browser from the folder, with no server and nothing fetched.

`markdown_html` converts the Markdown subset that dcbrl itself writes (``report.md``, a study's
``study.md``), not Markdown in general: ATX headings (``#`` to ``######``), paragraphs, pipe
tables as `report.markdown_table` writes them (a header row, a ``---`` row, body rows), bullet
lists (``- `` or ``* ``), numbered lists (``1. ``), fenced code blocks, inline code spans,
links ``[text](url)`` and images ``![alt](file)``. Emphasis (``*``/``_``) is not converted: our
reports do not use it, and the text holds user data (scenario descriptions, variant values,
parameter names such as ``p_cb``) that it would mangle. There are no dependencies: the
Markdown libraries are not among dcbrl's.

Every piece of text is escaped (`html.escape`), so Markdown or HTML inside user data shows as
written (a description ``<script>`` is text, never an element); raw HTML in the Markdown is
never passed through. The page's Content-Security-Policy forbids scripts and any load but its
own ``data:`` images and inline style, so nothing outside the file is fetched even by mistake.

Figures are embedded as ``<img src="data:...;base64,...">``: a referenced ``name.png`` is
replaced by ``name.svg`` when that file lies beside it (vector, smaller, sharp at any zoom),
else the PNG itself is embedded. An SVG is embedded as an image, not inlined as markup, because
each image is then its own document: matplotlib's element ids (markers, clip paths) cannot
clash between figures, its XML declaration, doctype and namespace URLs stay out of the page, and
nothing in an SVG can run or style the page. An image that is missing, not a file inside the
folder, or of an unknown type becomes a visible note instead of a broken link. The page is also
well-formed XML (every element closed, only numeric character references), so it can be checked
with an XML parser.
"""

from __future__ import annotations

import base64
import re
from html import escape
from pathlib import Path, PurePosixPath
from urllib.parse import unquote, urlsplit

__all__ = ["markdown_html", "write_html"]

#: The types of the images a page embeds, by file suffix.
IMAGE_TYPES = {".svg": "image/svg+xml", ".png": "image/png", ".jpg": "image/jpeg",
               ".jpeg": "image/jpeg", ".gif": "image/gif", ".webp": "image/webp"}
#: The URL schemes a link of the Markdown may keep as an anchor (others become text).
LINK_SCHEMES = ("http", "https", "mailto")

#: No script runs and nothing is loaded but the page's own data: images and inline style.
CSP = "default-src 'none'; img-src data:; style-src 'unsafe-inline'; base-uri 'none'"

STYLE = """
body { font-family: system-ui, -apple-system, "Segoe UI", Helvetica, Arial, sans-serif;
  line-height: 1.45; color: #1b1b1b; background: #fff; margin: 0; }
main { max-width: 78rem; margin: 0 auto; padding: 1rem 1.5rem 3rem; }
h1, h2, h3 { line-height: 1.2; }
h2 { border-bottom: 1px solid #ccc; padding-bottom: 0.2rem; margin-top: 2rem; }
code, pre { font-family: ui-monospace, "SFMono-Regular", Menlo, Consolas, monospace;
  font-size: 0.9em; background: #f3f3f3; border-radius: 3px; }
code { padding: 0 0.2em; }
pre { padding: 0.6em; overflow-x: auto; }
.table { overflow-x: auto; margin: 0.8rem 0; }
table { border-collapse: collapse; font-size: 0.9rem; }
th, td { border: 1px solid #bbb; padding: 0.25rem 0.5rem; text-align: left;
  vertical-align: top; }
th { background: #eee; vertical-align: bottom; }
tbody tr:nth-child(even) { background: #f8f8f8; }
.num { text-align: right; font-variant-numeric: tabular-nums; }
td.num { white-space: nowrap; }
.center { text-align: center; }
figure { margin: 1rem 0; }
img { max-width: 100%; height: auto; }
figcaption { color: #555; font-size: 0.9rem; }
.missing { display: inline-block; border: 1px dashed #b00; color: #b00; padding: 0.3rem 0.6rem; }
"""

_HEADING = re.compile(r"^(#{1,6})\s+(.*?)(?:\s+#+)?\s*$")
_BULLET = re.compile(r"^[-*]\s+(.*)$")
_NUMBERED = re.compile(r"^\d+[.)]\s+(.*)$")
_FENCE = re.compile(r"^(```+|~~~+)")
_IMAGE_LINE = re.compile(r"^!\[([^\]]*)\]\(([^()\s]+)\)$")
_DELIMITER = re.compile(r"^\s*:?-+:?\s*$")
#: Inline code, an image, or a link (its text without brackets, its URL without spaces).
_INLINE = re.compile(r"(?P<code>`+)(?P<body>.+?)(?P=code)"
                     r"|!\[(?P<alt>[^\]]*)\]\((?P<src>[^()\s]+)\)"
                     r"|\[(?P<text>[^\]]+)\]\((?P<href>[^()\s]+)\)")
#: A number as the reports write them: 97.32 %, 14.4 [14.0, 14.8], +1.5, 1e-05 (3 seeds).
_NUMBER = re.compile(r"^[-+]?(\d[\d,]*(\.\d*)?([eE][-+]?\d+)?|\.\d+|inf|nan)\s*%?"
                     r"(\s*\[[^\]]*\])?(\s*\([^)]*\))?$")
_PLACEHOLDERS = {"", "-", "n/a", "nan", "inf", "-inf"}


def markdown_html(markdown: str, folder: Path, *, title: str) -> str:
    """One self-contained HTML5 page of `markdown` (the subset dcbrl writes: module docstring),
    with the images it names embedded from `folder`; `title` is the page's ``<title>``."""
    body = "\n".join(_blocks(markdown.replace("\r\n", "\n").split("\n"), Path(folder)))
    return "\n".join([
        "<!DOCTYPE html>",
        '<html lang="en">',
        "<head>",
        '<meta charset="utf-8" />',
        f'<meta http-equiv="Content-Security-Policy" content="{escape(CSP)}" />',
        '<meta name="viewport" content="width=device-width, initial-scale=1" />',
        '<meta name="generator" content="dcbrl" />',
        f"<title>{escape(title)}</title>",
        f"<style>{STYLE}</style>",
        "</head>",
        "<body>",
        "<main>",
        body,
        "</main>",
        "</body>",
        "</html>",
        "",
    ])


def write_html(md_path: Path) -> Path:
    """Write the page of the Markdown file `md_path` (``report.md``, ``study.md``) beside it,
    with the same stem (``report.html``), and return its path. The title is the file's first
    ``#`` heading (its file name when it has none). Writes only that file; an `OSError` of
    reading or writing is raised as it is."""
    md_path = Path(md_path)
    text = md_path.read_text(encoding="utf-8")
    title = md_path.name
    for line in text.splitlines():
        m = _HEADING.match(line.strip())
        if m and len(m.group(1)) == 1:
            title = _plain(m.group(2))
            break
    out = md_path.with_suffix(".html")
    out.write_text(markdown_html(text, md_path.parent, title=title), encoding="utf-8")
    return out


# ---- blocks ----------------------------------------------------------------------------------


def _blocks(lines: list[str], folder: Path) -> list[str]:
    out: list[str] = []
    i, n = 0, len(lines)
    while i < n:
        line = lines[i]
        stripped = line.strip()
        if not stripped:
            i += 1
            continue
        fence = _FENCE.match(stripped)
        if fence:
            j = i + 1
            while j < n and not lines[j].strip().startswith(fence.group(1)):
                j += 1
            code = "\n".join(lines[i + 1:j])
            out.append(f"<pre><code>{escape(code)}</code></pre>")
            i = j + 1
            continue
        heading = _HEADING.match(stripped)
        if heading:
            level = len(heading.group(1))
            out.append(f"<h{level}>{_inline(heading.group(2), folder)}</h{level}>")
            i += 1
            continue
        if stripped.startswith("|"):
            j = i
            while j < n and lines[j].strip().startswith("|"):
                j += 1
            rows = [lines[k].strip() for k in range(i, j)]
            table = _table(rows, folder)
            if table is not None:
                out.append(table)
                i = j
                continue
        for pattern, tag in ((_BULLET, "ul"), (_NUMBERED, "ol")):
            if pattern.match(stripped):
                items, i = _list_items(lines, i, pattern)
                lis = "\n".join(f"<li>{_inline(item, folder)}</li>" for item in items)
                out.append(f"<{tag}>\n{lis}\n</{tag}>")
                break
        else:
            image = _IMAGE_LINE.match(stripped)
            if image:
                out.append(_figure(image.group(1), image.group(2), folder))
                i += 1
                continue
            j = i + 1
            while j < n and lines[j].strip() and not _starts_block(lines[j].strip()):
                j += 1
            text = " ".join(lines[k].strip() for k in range(i, j))
            out.append(f"<p>{_inline(text, folder)}</p>")
            i = j
    return out


def _starts_block(stripped: str) -> bool:
    """Whether a line ends the paragraph above it by starting another block."""
    return bool(_HEADING.match(stripped) or _FENCE.match(stripped) or stripped.startswith("|")
                or _BULLET.match(stripped) or _NUMBERED.match(stripped)
                or _IMAGE_LINE.match(stripped))


def _list_items(lines: list[str], i: int, pattern: re.Pattern[str]) -> tuple[list[str], int]:
    """The items of the list starting at line i (an indented line continues the item above)
    and the index of the line after it."""
    items: list[str] = []
    while i < len(lines):
        line = lines[i]
        m = pattern.match(line.strip())
        if m and not line[:1].isspace():
            items.append(m.group(1).strip())
        elif items and line[:1].isspace() and line.strip():
            items[-1] += " " + line.strip()
        else:
            break
        i += 1
    return items, i


def _cells(row: str) -> list[str]:
    """The cells of a pipe table row: the exact inverse of `report.markdown_table` for its rows
    (``| a | b |``, cells joined by ``" | "``, an empty cell included), else split at each
    unescaped ``|``."""
    row = row.strip()
    if len(row) >= 3 and row.startswith("| ") and row.endswith(" |"):
        return [c.strip() for c in row[2:-2].split(" | ")] if len(row) > 3 else [""]
    inner = row[1:] if row.startswith("|") else row
    inner = inner[:-1] if inner.endswith("|") and not inner.endswith("\\|") else inner
    return [c.strip().replace("\\|", "|") for c in re.split(r"(?<!\\)\|", inner)]


def _fit(cells: list[str], width: int) -> list[str]:
    """A body row's cells to the header's width: short rows padded; in a long one (a cell that
    held " | ") the extra cells are joined back into the last, so that no text is lost."""
    if len(cells) <= width:
        return cells + [""] * (width - len(cells))
    return [*cells[:width - 1], " | ".join(cells[width - 1:])]


def _table(rows: list[str], folder: Path) -> str | None:
    """A pipe table (header, delimiter row, body) as HTML; None when `rows` is not one."""
    if len(rows) < 2:
        return None
    header, delimiter = _cells(rows[0]), _cells(rows[1])
    if len(delimiter) != len(header) or not all(_DELIMITER.match(d) for d in delimiter):
        return None
    width = len(header)
    body = [_fit(_cells(r), width) for r in rows[2:]]
    align: list[str | None] = []
    for k, d in enumerate(delimiter):
        d = d.strip()
        if d.startswith(":") and d.endswith(":"):
            align.append("center")
        elif d.endswith(":"):
            align.append("num")
        elif d.startswith(":"):
            align.append(None)
        else:  # no alignment given: numbers right-aligned, the rest left
            column = [r[k].strip() for r in body]
            numeric = [c for c in column if c.lower() not in _PLACEHOLDERS]
            align.append("num" if numeric and all(_NUMBER.match(c) for c in numeric) else None)

    def cell(tag: str, text: str, k: int) -> str:
        cls = f' class="{align[k]}"' if align[k] else ""
        return f"<{tag}{cls}>{_inline(text, folder)}</{tag}>"

    head = "<tr>" + "".join(cell("th", c, k) for k, c in enumerate(header)) + "</tr>"
    trs = ["<tr>" + "".join(cell("td", c, k) for k, c in enumerate(r)) + "</tr>" for r in body]
    tbody = "<tbody>\n" + "\n".join(trs) + "\n</tbody>\n" if trs else ""
    return (f'<div class="table"><table>\n<thead>\n{head}\n</thead>\n{tbody}</table></div>')


# ---- inline ----------------------------------------------------------------------------------


def _inline(text: str, folder: Path) -> str:
    """Text with its code spans, images and links; everything else escaped as it is."""
    out: list[str] = []
    pos = 0
    for m in _INLINE.finditer(text):
        out.append(escape(text[pos:m.start()]))
        if m.group("code") is not None:
            out.append(f"<code>{escape(m.group('body').strip())}</code>")
        elif m.group("src") is not None:
            out.append(_image(m.group("alt"), m.group("src"), folder))
        else:
            out.append(_link(m.group("text"), m.group("href"), folder))
        pos = m.end()
    out.append(escape(text[pos:]))
    return "".join(out)


def _plain(text: str) -> str:
    """Inline Markdown as plain text (a title): code spans without backticks, links' text."""
    return _INLINE.sub(lambda m: m.group("body") or m.group("alt") or m.group("text") or "",
                       text).strip()


def _link(text: str, href: str, folder: Path) -> str:
    """An anchor for a link with a relative URL or an allowed scheme, else the text as written
    (a ``javascript:`` link in user data is not made a link)."""
    parts = urlsplit(href)
    if parts.scheme and parts.scheme.lower() not in LINK_SCHEMES:
        return escape(f"[{text}]({href})")
    return f'<a href="{escape(href)}">{_inline(text, folder)}</a>'


# ---- images ----------------------------------------------------------------------------------


def _figure(alt: str, src: str, folder: Path) -> str:
    caption = f"<figcaption>{escape(alt)}</figcaption>" if alt else ""
    return f"<figure>{_image(alt, src, folder)}{caption}</figure>"


def _image(alt: str, src: str, folder: Path) -> str:
    """An ``<img>`` with the image's bytes as a data URI (its SVG twin when there is one), or a
    visible note saying why it is not there."""
    path, problem = _image_file(src, folder)
    if path is None:
        return f'<span class="missing" role="note">{escape(f"image {src}: {problem}")}</span>'
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    kind = IMAGE_TYPES[path.suffix.lower()]
    return f'<img src="data:{kind};base64,{data}" alt="{escape(alt)}" />'


def _image_file(src: str, folder: Path) -> tuple[Path | None, str]:
    """The file to embed for an image reference: inside `folder`, of a known type, the ``.svg``
    beside a ``.png`` preferred; else None and why not."""
    parts = urlsplit(src)
    if parts.scheme or parts.netloc:
        return None, "not embedded (not a file of this folder)"
    rel = PurePosixPath(unquote(parts.path))
    if rel.is_absolute() or ".." in rel.parts or not rel.parts:
        return None, "not embedded (not a file of this folder)"
    if rel.suffix.lower() not in IMAGE_TYPES:
        return None, f"not embedded (not an image type: {', '.join(IMAGE_TYPES)})"
    path = folder.joinpath(*rel.parts)
    twin = path.with_suffix(".svg")
    if path.suffix.lower() == ".png" and twin.is_file():
        return twin, ""
    if not path.is_file():
        return None, f"missing (no file {rel} in {folder.name or folder})"
    return path, ""
