"""Screenshots of failed reports in headless Chromium, for docs/figures/ (shown in docs/report.md).

    taskmon demo --task bookshelf_place --out demo_bookshelf      # one per bundled simulated task
    python benchmarks/report_screenshots.py demo_bookshelf [demo_handover_r2h ...] --out docs/figures

For each demo folder (``reports/`` and ``data/`` as ``taskmon demo`` writes them): the first failed report
is rendered again from its report.json and trial (:func:`taskmon.pipeline.batch.rerender`, what
``taskmon report`` does), opened in Chromium, the video is sought to the failure's onset (a click on the
action timeline), and the page is saved as ``report_<task>.png``; the first demo's index page as
``report_index.png``. Exits 1 when the page logged a console error or the video did not load.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from chromium_cdp import Browser  # noqa: E402

from taskmon.common import NOMINAL  # noqa: E402
from taskmon.pipeline.batch import rerender  # noqa: E402
from taskmon.report.model import load_report  # noqa: E402

READY = """new Promise(function(done){var v=document.getElementById('video');if(!v){done(-1);return;}
  function answer(){done(v.readyState);}if(v.readyState>=2)answer();else{
  v.addEventListener('loadeddata',answer);v.addEventListener('error',answer);setTimeout(answer,15000);}})"""


def first_failed(demo: Path) -> Path | None:
    for path in sorted((demo / "reports").glob("*/report.json")):
        if load_report(path).verdict != NOMINAL:
            return path
    return None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("demos", nargs="+", type=Path)
    parser.add_argument("--out", type=Path, default=Path("docs/figures"))
    parser.add_argument("--height", type=int, default=2300, help="pixels of the page kept from the top")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    bad = 0
    with Browser(width=1150, height=900) as browser, tempfile.TemporaryDirectory() as tmp:
        for k, demo in enumerate(args.demos):
            path = first_failed(demo)
            if path is None:
                print(f"{demo}: no failed report", file=sys.stderr)
                bad += 1
                continue
            report = load_report(path)
            folder = Path(tmp) / report.task
            _, problems = rerender(path, folder, demo / "data" / path.parent.name)
            for problem in problems:
                print(f"{demo}: {problem}", file=sys.stderr)
            browser.errors.clear()
            browser.open(folder / "report.html")
            ready = browser.evaluate(READY)
            first = min((a for a in report.actions if a.verdict != NOMINAL and a.onset is not None),
                        key=lambda a: a.onset, default=None)  # type: ignore[arg-type, return-value]
            if first is not None:  # show the onset in the video: seek there as an operator would
                browser.evaluate(f"""new Promise(function(done){{var v=document.getElementById('video');
                  var s=document.querySelector("svg[aria-label='action timeline']");
                  if(!v){{done(0);return;}}
                  var t=+s.dataset.t0,u=+s.dataset.t1,x0=+s.dataset.x0,x1=+s.dataset.x1,r=s.getBoundingClientRect();
                  var x=x0+({first.onset}-t)/(u-t)*(x1-x0);
                  s.dispatchEvent(new MouseEvent('click',{{clientX:r.left+x/s.viewBox.baseVal.width*r.width,
                    clientY:r.top+5,bubbles:true}}));
                  v.addEventListener('seeked',function(){{setTimeout(function(){{done(1);}},300);}},{{once:true}});
                  setTimeout(function(){{done(0);}},5000);}})""")
            browser.evaluate("window.scrollTo(0,0)")
            shot = browser.screenshot(args.out / f"report_{report.task}.png", max_height=args.height)
            print(f"{shot}: {report.trial} ({report.verdict} in {report.failed_action}), video readyState {ready}, "
                  f"console errors {len(browser.errors)}")
            if ready < 2 or browser.errors:
                bad += 1
                print("\n".join(browser.errors), file=sys.stderr)
            if k == 0 and (demo / "reports" / "index.html").exists():
                browser.open(demo / "reports" / "index.html")
                shot = browser.screenshot(args.out / "report_index.png", max_height=900)
                print(f"{shot}: index, console errors {len(browser.errors)}")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
