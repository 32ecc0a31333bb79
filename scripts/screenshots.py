"""Look at the HTML report of a tiny `competency evaluate` and at the built docs site the
way a reader does: every local image and link checked (a broken one fails the script,
each named on its own line), then a screenshot of each page taken with the system's
headless Chromium, kept small, under ``docs/screenshots/``.

    python scripts/screenshots.py                 # make docs first: it reads site/
    python scripts/screenshots.py --site site --out docs/screenshots

Chromium comes from the operating system's packages (``apt-get install chromium``); the
script never downloads one. Exit status: 0 when every image and link resolves and every
screenshot was taken, 1 otherwise.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit

ROOT = Path(__file__).resolve().parent.parent
BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
"""The names a system's Chromium goes by."""

SITE_PAGES = ("index.html", "getting-started/index.html", "reference/api/index.html")
"""The docs site's pages screenshotted (every page is checked for broken links)."""

WIDTH, HEIGHT = 1100, 1400
"""The browser window, in CSS pixels: a laptop's, the page's first screen and a half."""


class _Refs(HTMLParser):
    """The ``img src`` and ``a href`` (and ``link href``, ``script src``) of a page."""

    def __init__(self) -> None:
        super().__init__()
        self.refs: list[tuple[str, str]] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        wanted = {"img": "src", "a": "href", "link": "href", "script": "src", "source": "src"}
        name = wanted.get(tag)
        for key, value in attrs:
            if key == name and value:
                self.refs.append((tag, value))


def local_target(page: Path, ref: str, root: Path) -> Path | None:
    """The file a reference of ``page`` points at (a path from ``/`` from the site's
    ``root``), or None where it leaves the page's files (another site, a ``data:`` image,
    an anchor of the page itself)."""
    parts = urlsplit(ref)
    if parts.scheme or parts.netloc or ref.startswith(("#", "data:", "mailto:", "javascript:")):
        return None
    if not parts.path:
        return None
    path = unquote(parts.path)
    base = root if path.startswith("/") else page.parent
    target = (base / path.lstrip("/")).resolve()
    return target / "index.html" if target.is_dir() or ref.endswith("/") else target


def broken_refs(pages: list[Path], root: Path) -> list[str]:
    """``page: <tag> ref -> missing path`` of every local reference of ``pages`` (under the
    site ``root``) that resolves to no file."""
    broken = []
    for page in pages:
        parser = _Refs()
        parser.feed(page.read_text(errors="replace"))
        for tag, ref in parser.refs:
            target = local_target(page, ref, root)
            if target is not None and not target.is_file():
                broken.append(f"{page}: <{tag}> {ref} -> {target} is missing")
    return broken


def browser() -> str:
    """The system's Chromium, or exit with one line saying how to get it."""
    for name in BROWSERS:
        found = shutil.which(name)
        if found:
            return found
    sys.exit(f"no Chromium on the PATH ({', '.join(BROWSERS)}): apt-get install chromium")


def screenshot(chrome: str, page: Path, png: Path) -> None:
    """``page`` as the headless browser renders it, as a small PNG ``png``."""
    with tempfile.TemporaryDirectory() as profile:
        cmd = [
            chrome,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--hide-scrollbars",
            f"--user-data-dir={profile}",
            f"--window-size={WIDTH},{HEIGHT}",
            f"--screenshot={png}",
            page.resolve().as_uri(),
        ]
        result = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    if result.returncode != 0 or not png.is_file():
        tail = (result.stderr or result.stdout).strip().splitlines()[-1:]
        raise SystemExit(f"{chrome} took no screenshot of {page}: {' '.join(tail)}")
    _shrink(png)


def _shrink(png: Path) -> None:
    """Half the size and a 256-colour palette: a page stays readable at a tenth the bytes."""
    from PIL import Image

    with Image.open(png) as im:
        small = im.convert("RGB").resize((im.width // 2, im.height // 2), Image.LANCZOS)
    small.quantize(256).save(png, optimize=True)


def evaluate_report(folder: Path) -> Path:
    """Run a tiny `competency evaluate` into ``folder``; its ``report.html``."""
    cmd = [sys.executable, "-m", "competency.cli", "evaluate", "--preset", "tiny"]
    cmd += ["--variant", "cartpole-stochastic", "--out", str(folder)]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=ROOT)
    if result.returncode != 0:
        raise SystemExit(f"competency evaluate failed: {result.stderr.strip()[-500:]}")
    return folder / "report.html"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--site", type=Path, default=ROOT / "site", help="the built docs site")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "screenshots")
    ap.add_argument("--report", type=Path, help="an evaluate report folder (default: run one)")
    args = ap.parse_args(argv)
    if not (args.site / "index.html").is_file():
        sys.exit(f"{args.site} holds no built site (index.html): run make docs first")
    chrome = browser()
    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        if args.report is not None:
            report = args.report / "report.html"
        else:
            report = evaluate_report(Path(tmp) / "report")
        pages = [report, *sorted(args.site.rglob("*.html"))]
        broken = broken_refs([report], report.parent) + broken_refs(pages[1:], args.site)
        for line in broken:
            print(f"broken: {line}")
        shots = {"evaluate-report.png": report}
        for rel in SITE_PAGES:
            if (args.site / rel).is_file():
                name = rel.removesuffix("index.html").removesuffix(".html").strip("/")
                shots[f"docs-{name.replace('/', '-') or 'home'}.png"] = args.site / rel
            else:
                broken.append(f"{args.site / rel} is missing")
                print(f"broken: {args.site / rel} is missing")
        for name, page in shots.items():
            screenshot(chrome, page, args.out / name)
            print(f"{page} -> {args.out / name} ({(args.out / name).stat().st_size // 1024} KiB)")
    print(f"{len(pages)} pages checked, {len(broken)} broken references")
    return 1 if broken else 0


if __name__ == "__main__":
    sys.exit(main())
