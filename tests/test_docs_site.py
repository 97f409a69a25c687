"""The built documentation site, read as a browser would get it (issue 37): it builds with
warnings as errors, its landing page is the front page, and every table renders whole.

A bare ``|`` inside a Markdown cell splits it, and the HTML does not show it by its cell count:
the table extension (GFM's rule) drops a row's extra cells and pads short rows, so the row is
shifted, not longer. So the tables are checked twice: in the built HTML, each row's cells
against its header's, and in every Markdown source the site includes (the pages and the
reproductions' generated tables), each row's unescaped ``|`` against its header's."""

import re
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parents[1] / "docs"
# one process builds the site once for every test here (a module fixture is per process)
pytestmark = pytest.mark.same_process("docs site")


class Tables(HTMLParser):
    """Each ``<table>``'s rows as their cell counts (``colspan`` counted)."""

    def __init__(self):
        super().__init__()
        self.tables: list[list[int]] = []
        self._row: int | None = None

    def handle_starttag(self, tag, attrs):
        if tag == "table":
            self.tables.append([])
        elif tag == "tr" and self.tables:
            self._row = 0
        elif tag in ("td", "th") and self._row is not None:
            self._row += int(dict(attrs).get("colspan") or 1)

    def handle_endtag(self, tag):
        if tag == "tr" and self._row is not None:
            self.tables[-1].append(self._row)
            self._row = None


def cells_per_row(html: str) -> list[list[int]]:
    parser = Tables()
    parser.feed(html)
    return parser.tables


def test_the_checker_sees_a_split_cell():
    # what issue 37 saw on the Fig. 4.2 page: a cell's "|A1|" read as two more cell borders
    good = "<table><tr><th>a</th><th>b</th></tr><tr><td>1</td><td>2</td></tr></table>"
    split = "<table><tr><th>a</th><th>b</th></tr><tr><td>1</td><td>2</td><td></td><td>3</td></tr></table>"
    assert cells_per_row(good) == [[2, 2]]
    assert cells_per_row(split) == [[2, 4]]


def markdown_cells(line: str) -> int:
    """The cells of one Markdown table row: its ``|`` borders, less escaped ones. A ``|`` inside
    a code span splits the cell too (GFM's rule, and markdown-it's, which MyST uses): only ``\\|``
    does not."""
    line = line.strip().replace("\\|", "")
    return line.strip("|").count("|") + 1


def markdown_tables(text: str) -> list[list[int]]:
    """Each Markdown table's rows (header first, the ``|---|`` line skipped) as cell counts."""
    tables: list[list[int]] = []
    inside, fence = False, False
    for line in text.splitlines():
        if line.lstrip().startswith("```"):
            fence = not fence
        if fence or not line.lstrip().startswith("|"):
            inside = False
            continue
        if not inside:
            tables.append([])
            inside = True
        if not re.fullmatch(r"\s*\|?(\s*:?-+:?\s*\|)+\s*:?-*:?\s*", line):
            tables[-1].append(markdown_cells(line))
    return tables


def test_the_markdown_checker_sees_a_bare_pipe_and_passes_an_escaped_one():
    assert markdown_tables("| a | b |\n|---|---|\n| \\|A1\\| | 2 |\n") == [[2, 2]]
    assert markdown_tables("| a | b |\n|---|---|\n| |A1| | 2 |\n") == [[2, 4]]
    assert markdown_tables("| a | b |\n|---|---|\n| `x | y` | 2 |\n") == [[2, 3]]
    assert markdown_tables("| a | b |\n|---|---|\n| `x \\| y` | 2 |\n") == [[2, 2]]


def test_every_markdown_table_the_site_includes_has_its_headers_cells_in_each_row():
    sources = sorted(p for p in DOCS.rglob("*.md") if "_build" not in p.parts) + [DOCS.parent / "README.md"]
    checked, bad = 0, []
    for source in sources:
        for k, rows in enumerate(markdown_tables(source.read_text())):
            checked += 1
            if any(n != rows[0] for n in rows):
                bad.append(f"{source.relative_to(DOCS.parent)} table {k}: cells per row {rows}")
    assert checked > 15, checked
    assert not bad, "\n".join(bad)


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    out = tmp_path_factory.mktemp("site")
    done = subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
                           "-d", str(out / ".doctrees"), str(DOCS), str(out)],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-4000:]
    return out


def test_the_landing_page_is_the_front_page_and_every_page_is_built(site):
    index = (site / "index.html").read_text()
    assert "Set-up: two commands" in index and "I want to" in index
    for page in ("install", "guide", "models", "model_based", "twins", "tuning", "hil", "cli",
                 "performance", "reproductions/index", "reproductions/fig4_2", "tutorials/index"):
        assert (site / f"{page}.html").is_file(), page
    cli = (site / "cli.html").read_text()
    assert "softctl run --plant pneumatic --controller mpc" in cli and "--babble-kind" in cli


def test_every_table_on_every_page_has_its_headers_cells_in_each_row(site):
    pages = sorted(p for p in site.rglob("*.html") if "_modules" not in p.parts)
    checked, bad = 0, []
    for page in pages:
        for k, rows in enumerate(cells_per_row(page.read_text())):
            checked += 1
            if rows and any(n != rows[0] for n in rows):
                bad.append(f"{page.relative_to(site)} table {k}: cells per row {rows}")
    assert checked > 20, checked           # the reproductions' and performance's tables among them
    assert not bad, "\n".join(bad)


def test_every_tutorial_ran_and_its_figures_are_in_the_page(site):
    """The tutorials are executed by the build (myst-nb): each page has the outputs of its
    cells and at least one figure, an image file that the build wrote."""
    tutorials = sorted(p.stem for p in (DOCS / "tutorials").glob("*.md") if p.stem != "index")
    assert {"first_run", "own_controller", "analysis"} <= set(tutorials)
    for name in tutorials:
        html = (site / "tutorials" / f"{name}.html").read_text()
        images = re.findall(r'<img[^>]+src="([^"]+)"', html)
        assert images, f"{name}: no figure"
        for src in images:
            assert (site / "tutorials" / src).resolve().is_file(), (name, src)
        assert "cell_output" in html, f"{name}: no cell outputs (not executed?)"
    first = (site / "tutorials" / "first_run.html").read_text()
    assert re.search(r"MAE \d+\.\d+ mm", first), "the first run's MAE is not on its page"
