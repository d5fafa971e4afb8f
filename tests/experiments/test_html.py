"""Tests of report.html (`dcbrl.experiments.html`): the Markdown subset dcbrl writes made into
one self-contained page, its figures embedded, all text escaped; rendered in a headless browser
where one is installed."""

from __future__ import annotations

import base64
import re
import shutil
import subprocess
import xml.etree.ElementTree as ET
from collections import Counter
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure
from PIL import Image

from dcbrl.experiments.html import markdown_html, write_html
from dcbrl.experiments.report import markdown_table

EVIL = "<script>alert(1)</script>"
#: Pure colours of the test figures: the SVG of a pair, its PNG (must not be shown), a lone PNG.
RED, GREEN, BLUE = (1.0, 0.0, 0.0), (0.0, 0.8, 0.0), (0.0, 0.0, 1.0)


def _figure(path: Path, color: tuple[float, float, float]) -> Path:
    """A small figure filled with one colour, written as `path` (.png or .svg)."""
    fig = Figure(figsize=(2, 1.5), dpi=50)
    fig.patch.set_facecolor(color)
    ax = fig.add_axes((0.1, 0.1, 0.8, 0.8))
    ax.set_facecolor(color)
    ax.plot([0, 1], [0, 1], color="white")
    fig.savefig(path, facecolor=color)
    return path


def _report(folder: Path) -> Path:
    """A small report.md with every construct dcbrl writes, a `<script>` in user-data places,
    figures a (SVG beside its PNG), b (PNG only) and c (missing); returns its path."""
    _figure(folder / "a.png", GREEN)
    _figure(folder / "a.svg", RED)
    _figure(folder / "b.png", BLUE)
    lines = [
        f"# Experiment report: scenario `x{EVIL}`",
        "",
        "![a](a.png)",
        "",
        "![b](b.png)",
        "",
        f"Scenario: `x`: {EVIL} & more; see [the spec](https://example.org/spec) "
        "or [bad](javascript:alert(1)).",
        "A second line of the same paragraph, with p_cb and hits_per_episode as they are.",
        "",
        "## Success rate",
        "",
        *markdown_table(["algorithm", "seeds", "success rate [95 % CI]", "note"],
                        [["DCBRL", "3", "97.32 % [96.89, 97.70]", EVIL],
                         ["MA-QL", "3", "n/a", ""],
                         [f"x{EVIL}", "3", "91.15 % [90.46, 91.80]", "a | b"]]),
        "",
        "### Parameters",
        "",
        *markdown_table(["parameter", "value(s)"], [["`alpha`", "`0.1`"], ["`name`", "`\"<b>\"`"]]),
        "",
        "- package version(s): `0.1.0`",
        f"- {EVIL}",
        "  continued",
        "",
        "1. first",
        "2. second",
        "",
        "```",
        f"raw {EVIL}",
        "```",
        "",
        "## Figures",
        "",
        "![c](c.png)",
        "",
    ]
    md = folder / "report.md"
    md.write_text("\n".join(lines), encoding="utf-8")
    return md


def _tree(page: str) -> ET.Element:
    """The page parsed as XML (it is written well-formed), namespace-free tags."""
    return ET.fromstring(page)


class _Tags(HTMLParser):
    """Counts start tags and collects attributes and text of an HTML page (a browser's DOM)."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.tags: Counter[str] = Counter()
        self.attrs: list[tuple[str, dict[str, str | None]]] = []
        self.text: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags[tag] += 1
        self.attrs.append((tag, dict(attrs)))

    def handle_data(self, data: str) -> None:
        self.text.append(data)


def _parse(page: str) -> _Tags:
    p = _Tags()
    p.feed(page)
    p.close()
    return p


def test_constructs(tmp_path: Path) -> None:
    md = _report(tmp_path)
    page = markdown_html(md.read_text(encoding="utf-8"), tmp_path, title="T")
    root = _tree(page)
    assert root.tag == "html"
    assert [e.text for e in root.iter("title")] == ["T"]
    assert len(list(root.iter("h1"))) == 1
    assert [("".join(h.itertext())) for h in root.iter("h2")] == ["Success rate", "Figures"]
    assert ["".join(h.itertext()) for h in root.iter("h3")] == ["Parameters"]
    tables = list(root.iter("table"))
    assert len(tables) == 2
    first = tables[0]
    head = first.find("thead")
    assert head is not None
    assert [th.text for th in head.iter("th")] == ["algorithm", "seeds", "success rate [95 % CI]",
                                                   "note"]
    body = first.find("tbody")
    assert body is not None
    rows = body.findall("tr")
    assert len(rows) == 3 and all(len(r.findall("td")) == 4 for r in rows)
    assert rows[1][3].text is None  # the empty cell stays a cell
    assert rows[2][3].text == "a | b"  # a " | " inside a cell is kept in it
    # numbers right-aligned, text not
    classes = [td.get("class") for td in rows[0]]
    assert classes == [None, "num", "num", None]
    params = tables[1].find("tbody")
    assert params is not None
    codes = [c.text for c in params.iter("code")]
    assert codes == ["alpha", "0.1", "name", '"<b>"']  # escaped on the way, text again here
    items = [li for ul in root.iter("ul") for li in ul.iter("li")]
    assert len(items) == 2
    assert "".join(items[1].itertext()) == f"{EVIL} continued"
    assert ["".join(li.itertext()) for ol in root.iter("ol") for li in ol.iter("li")] == [
        "first", "second"]
    assert ["".join(p.itertext()) for p in root.iter("pre")] == [f"raw {EVIL}"]
    paragraph = next(p for p in root.iter("p") if "Scenario" in "".join(p.itertext()))
    text = "".join(paragraph.itertext())
    assert "A second line of the same paragraph, with p_cb and hits_per_episode" in text
    links = list(paragraph.iter("a"))
    assert [(a.get("href"), a.text) for a in links] == [("https://example.org/spec", "the spec")]
    assert "[bad](javascript:alert(1))" in text  # a javascript: link is left as text
    assert root.find(".//style") is not None


def test_text_is_escaped(tmp_path: Path) -> None:
    md = _report(tmp_path)
    page = markdown_html(md.read_text(encoding="utf-8"), tmp_path, title=f"t{EVIL}")
    tags = _parse(page)
    assert tags.tags["script"] == 0 and tags.tags["b"] == 0
    assert "<script" not in page.lower()
    escaped = "&lt;script&gt;alert(1)&lt;/script&gt;"
    assert page.count(escaped) == 7  # title, h1, paragraph, table cell (x2), list item, code block
    root = _tree(page)
    cell = [td for td in root.iter("td") if td.text == EVIL]
    assert len(cell) == 1
    assert "".join(next(root.iter("h1")).itertext()) == f"Experiment report: scenario x{EVIL}"


def test_images_are_embedded(tmp_path: Path) -> None:
    md = _report(tmp_path)
    page = markdown_html(md.read_text(encoding="utf-8"), tmp_path, title="T")
    root = _tree(page)
    images = list(root.iter("img"))
    assert [i.get("alt") for i in images] == ["a", "b"]
    found = []
    for img in images:
        src = img.get("src") or ""
        m = re.fullmatch(r"data:(image/[a-z+]+);base64,([A-Za-z0-9+/=]+)", src)
        assert m, src[:80]
        found.append((m.group(1), base64.b64decode(m.group(2), validate=True)))
    # the SVG beside a.png is embedded instead of the PNG, b.png as it is
    assert found == [("image/svg+xml", (tmp_path / "a.svg").read_bytes()),
                     ("image/png", (tmp_path / "b.png").read_bytes())]
    figures = list(root.iter("figure"))
    assert ["".join(f.find("figcaption").itertext()) for f in figures  # type: ignore[union-attr]
            ] == ["a", "b", "c"]
    missing = [s for s in root.iter("span") if s.get("class") == "missing"]
    assert len(missing) == 1 and "c.png" in (missing[0].text or "")
    assert "missing" in (missing[0].text or "")


def test_images_not_from_this_folder(tmp_path: Path) -> None:
    folder = tmp_path / "report"
    folder.mkdir()
    _figure(tmp_path / "outside.png", BLUE)
    md = "\n\n".join(["![o](../outside.png)", "![r](https://example.org/x.png)",
                      "![abs](/etc/passwd.png)", "![t](notes.txt)"])
    root = _tree(markdown_html(md, folder, title="T"))
    assert not list(root.iter("img"))
    notes = [s.text or "" for s in root.iter("span") if s.get("class") == "missing"]
    assert len(notes) == 4
    assert all("not embedded" in n for n in notes)


def test_no_external_loads(tmp_path: Path) -> None:
    md = _report(tmp_path)
    page = markdown_html(md.read_text(encoding="utf-8"), tmp_path, title="T")
    tags = _parse(page)
    assert tags.tags["link"] == 0 and tags.tags["script"] == 0 and tags.tags["iframe"] == 0
    for tag, attrs in tags.attrs:
        for name, value in attrs.items():
            if name in ("src", "srcset", "data", "poster", "action"):
                assert not re.match(r"\s*(https?:)?//", value or ""), (tag, name)
            if name == "href":
                assert tag == "a", tag
    # the only URL of the page is the Markdown's own link
    assert re.findall(r"https?://[^\s\"'<>]*", page) == ["https://example.org/spec"]
    assert "url(" not in page and "@import" not in page
    csp = [a for t, a in tags.attrs if t == "meta" and a.get("http-equiv")]
    assert csp and "default-src 'none'" in (csp[0]["content"] or "")


def test_write_html(tmp_path: Path) -> None:
    md = _report(tmp_path)
    before = sorted(p.name for p in tmp_path.iterdir())
    out = write_html(md)
    assert out == tmp_path / "report.html"
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([*before, "report.html"])
    page = out.read_text(encoding="utf-8")
    root = _tree(page)
    assert [t.text for t in root.iter("title")] == [f"Experiment report: scenario x{EVIL}"]
    assert page == markdown_html(md.read_text(encoding="utf-8"), tmp_path,
                                 title=f"Experiment report: scenario x{EVIL}")
    study = tmp_path / "study.md"
    study.write_text("no heading\n", encoding="utf-8")
    page = write_html(study).read_text(encoding="utf-8")
    assert [t.text for t in _tree(page).iter("title")] == ["study.md"]


def test_markdown_table_round_trip(tmp_path: Path) -> None:
    """Every table `report.markdown_table` writes comes back cell by cell, empty cells too."""
    header = ["a", "b", "c"]
    body = [["", "x", ""], ["1", "", "2 %"], ["", "", ""]]
    root = _tree(markdown_html("\n".join(markdown_table(header, body)), tmp_path, title="T"))
    assert [th.text for th in root.iter("th")] == header
    got = [[td.text or "" for td in tr.iter("td")] for tr in root.iter("tr")][1:]
    assert got == body


# ---- in a browser ----------------------------------------------------------------------------

BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable", "chrome")


def _browser() -> str:
    """A Chromium-family browser to run headless (the flags below are Chromium's); skips the
    test when none is installed."""
    for name in BROWSERS:
        found = shutil.which(name)
        if found:
            return found
    pytest.skip("no headless browser installed (chromium, google-chrome)")


def _run(browser: str, tmp_path: Path, *args: str) -> subprocess.CompletedProcess[str]:
    cmd = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
           "--disable-extensions", "--disable-background-networking",
           f"--user-data-dir={tmp_path / 'profile'}", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=True,
                          stdin=subprocess.DEVNULL)


def test_in_browser_dom(tmp_path: Path) -> None:
    browser = _browser()
    out = write_html(_report(tmp_path))
    dom = _run(browser, tmp_path, "--dump-dom", out.as_uri()).stdout
    tags = _parse(dom)
    assert tags.tags["table"] == 2 and tags.tags["thead"] == 2
    assert tags.tags["tr"] == 1 + 3 + 1 + 2
    assert tags.tags["img"] == 2 and tags.tags["script"] == 0
    assert all((a.get("src") or "").startswith("data:image/") for t, a in tags.attrs if t == "img")
    assert EVIL in "".join(tags.text)  # shown as text


def test_in_browser_pixels(tmp_path: Path) -> None:
    """The figures are decoded and drawn: the SVG's red and the lone PNG's blue are on the
    screenshot, the PNG hidden behind the SVG (green) is not."""
    browser = _browser()
    out = write_html(_report(tmp_path))
    shot = tmp_path / "shot.png"
    _run(browser, tmp_path, "--window-size=900,1000", "--hide-scrollbars",
         f"--screenshot={shot}", out.as_uri())
    rgb = np.asarray(Image.open(shot).convert("RGB")).astype(int)

    def pixels(color: tuple[float, float, float]) -> int:
        target = np.array([round(255 * c) for c in color])
        return int(np.sum(np.all(np.abs(rgb - target) <= 8, axis=-1)))

    assert pixels(RED) > 2000
    assert pixels(BLUE) > 2000
    assert pixels(GREEN) == 0
