"""One self-contained HTML page per report: a header, text, tables and embedded PNG plots.

Every report (survey report, survey solve --report, calib ceiling/intrinsics --report) builds an
``HtmlReport`` and writes it next to its PNGs. The page needs nothing else: images are embedded as
``data:image/png;base64,...`` URIs, the style sheet is inline, there are no scripts and no
external links, so the one file can be mailed or archived on its own. The PNGs are also written
beside it (``write_images=True``) for use elsewhere (docs, slides).

The header says what the report is, when it was made (UTC) by which ceilnav version, and its
inputs (name -> path or value).

Example:
    >>> import tempfile, pathlib
    >>> rep = HtmlReport("survey report", inputs={"map": "map.yaml"})
    >>> rep.text("All good.")
    >>> rep.table(["cross", "rms (px)"], [["L0000", 0.21], ["L0001", 0.18]])
    >>> out = pathlib.Path(tempfile.mkdtemp())
    >>> path = rep.write(out)
    >>> "<table" in path.read_text() and path.name
    'report.html'
"""

from __future__ import annotations

import base64
import html
import math
import numbers
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from ceilnav.errors import CeilnavError
from ceilnav.formats.atomic import atomic_write_bytes, atomic_write_text, check_writable

_STYLE = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:2em auto;
max-width:1100px;padding:0 1em;color:#222}
h1{font-size:1.6em;margin-bottom:.2em}h2{font-size:1.25em;margin-top:1.6em;
border-bottom:1px solid #ddd}
table{border-collapse:collapse;margin:.6em 0;font-size:.92em}
th,td{border:1px solid #ccc;padding:.25em .6em;text-align:left}th{background:#f3f3f3}
td.num{text-align:right;font-variant-numeric:tabular-nums}
figure{margin:1em 0}figure img{max-width:100%;border:1px solid #eee}
figcaption{font-size:.9em;color:#555}
.header td{border:none;padding:.1em .8em .1em 0}
pre{background:#f7f7f7;padding:.6em;overflow-x:auto;font-size:.88em}
.flag{color:#b00;font-weight:600}
"""


@dataclass
class _Figure:
    name: str
    png: bytes
    caption: str


@dataclass
class HtmlReport:
    """A report page being built; blocks appear in the order they are added.

    title:  what the report is (the page's heading).
    inputs: name -> value shown in the header (paths, options); insertion order kept.
    """

    title: str
    inputs: dict = field(default_factory=dict)
    created: datetime = field(default_factory=lambda: datetime.now(timezone.utc))
    _blocks: list = field(default_factory=list)

    # ---------------------------------------------------------------------------- building
    def heading(self, text: str) -> None:
        """A section heading."""
        self._blocks.append(f"<h2>{html.escape(text)}</h2>")

    def text(self, text: str, css_class: str | None = None) -> None:
        """A paragraph of plain text (escaped)."""
        cls = f' class="{css_class}"' if css_class else ""
        self._blocks.append(f"<p{cls}>{html.escape(text)}</p>")

    def preformatted(self, text: str) -> None:
        """Monospaced text, e.g. what a command printed."""
        self._blocks.append(f"<pre>{html.escape(text)}</pre>")

    def table(self, header, rows, caption: str | None = None) -> None:
        """A table: header (K,) names, rows of K cells; floats shown with 4 significant digits."""
        header = list(header)
        out = ["<table>"]
        if caption:
            out.append(f"<caption>{html.escape(caption)}</caption>")
        out.append("<tr>" + "".join(f"<th>{html.escape(str(h))}</th>" for h in header) + "</tr>")
        for row in rows:
            row = list(row)
            if len(row) != len(header):
                raise ValueError(f"a table row has {len(row)} cells, the header {len(header)}")
            out.append("<tr>" + "".join(_cell(c) for c in row) + "</tr>")
        out.append("</table>")
        self._blocks.append("\n".join(out))

    def figure(self, name: str, png: bytes, caption: str = "") -> None:
        """A PNG plot: embedded in the page, and written as ``name`` beside it."""
        if not png.startswith(b"\x89PNG"):
            raise ValueError(f"{name}: not PNG data")
        if any(f.name == name for f in self.figures):
            raise ValueError(f"{name}: a figure of that name is already in the report")
        fig = _Figure(name, png, caption)
        self._blocks.append(fig)

    @property
    def figures(self) -> list:
        return [b for b in self._blocks if isinstance(b, _Figure)]

    # ---------------------------------------------------------------------------- output
    def render(self) -> str:
        """The whole page as one string."""
        from importlib.metadata import PackageNotFoundError, version

        try:
            ver = version("ceilnav")
        except PackageNotFoundError:
            ver = "unknown"
        head = [("report", self.title),
                ("created", self.created.strftime("%Y-%m-%d %H:%M:%S UTC")),
                ("ceilnav", ver)] + [(k, v) for k, v in self.inputs.items()]
        rows = "\n".join(f"<tr><td><b>{html.escape(str(k))}</b></td><td>{html.escape(str(v))}"
                         f"</td></tr>" for k, v in head)
        body = []
        for b in self._blocks:
            if isinstance(b, _Figure):
                data = base64.b64encode(b.png).decode("ascii")
                cap = html.escape(b.caption or b.name)
                body.append(f'<figure><img alt="{html.escape(b.name)}" '
                            f'src="data:image/png;base64,{data}">'
                            f"<figcaption>{cap} ({html.escape(b.name)})</figcaption></figure>")
            else:
                body.append(b)
        title = html.escape(self.title)
        return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
                f"<title>{title}</title><style>{_STYLE}</style></head><body>\n"
                f"<h1>{title}</h1>\n<table class=\"header\">{rows}</table>\n"
                + "\n".join(body) + "\n</body></html>\n")

    def paths(self, folder, name: str = "report.html", write_images: bool = True) -> list[Path]:
        """The files ``write`` would write (to check them before a long run)."""
        folder = Path(folder)
        return [folder / name] + ([folder / f.name for f in self.figures] if write_images else [])

    def write(self, folder, name: str = "report.html", force: bool = False,
              write_images: bool = True) -> Path:
        """Write the page (and, with ``write_images``, each PNG beside it) atomically.

        All destinations are checked first, so a refusal (an existing file without ``force``)
        leaves nothing half written. Returns the page's path.
        """
        folder = Path(folder)
        for p in self.paths(folder, name, write_images):
            check_writable(p, force)
        if write_images:
            for f in self.figures:
                atomic_write_bytes(folder / f.name, f.png, force=force)
        page = folder / name
        atomic_write_text(page, self.render(), force=force)
        return page


def _cell(c) -> str:
    if isinstance(c, bool) or c is None:
        return f"<td>{'' if c is None else c}</td>"
    if isinstance(c, numbers.Integral):
        return f'<td class="num">{int(c)}</td>'
    if isinstance(c, numbers.Real):
        c = float(c)
        txt = "-" if not math.isfinite(c) else f"{c:.4g}"
        return f'<td class="num">{txt}</td>'
    return f"<td>{html.escape(str(c))}</td>"


def figure_png(fig, dpi: int = 90) -> bytes:
    """The PNG bytes of a matplotlib figure (closed afterwards)."""
    import io

    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    return buf.getvalue()


def check_report_folder(folder, names, force: bool = False, option: str = "--report") -> Path:
    """Fail early (before a long run): ``folder`` is a file, or one of the report's files
    ``names`` exists and force is off. The folder itself may not exist yet."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise CeilnavError(f"{folder}: {option} expects a folder, this is a file")
    for name in names:
        check_writable(folder / name, force)
    return folder
