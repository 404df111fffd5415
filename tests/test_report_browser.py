"""The report and the index in a real browser: headless Chromium (Debian's ``chromium``), skipped without one.

No console errors; the embedded video decodes (``readyState >= 2``) with the trial's duration; a click on
the timeline seeks the video to that moment and the playhead follows; the index sorts and filters.
"""

from __future__ import annotations

import pytest
from chromium_cdp import Browser, find_chromium
from taskmon_plugins.expectations import ExpectationDetector
from test_report_html import task, trial

from taskmon.monitor.offline import monitor_trial
from taskmon.pipeline.batch import render
from taskmon.report.html import write_index

pytestmark = pytest.mark.skipif(find_chromium() is None, reason="no chromium installed (apt-get install chromium)")

READY = """new Promise(function(done){var v=document.getElementById('video');
  function answer(){done({ready:v.readyState,duration:v.duration,error:v.error&&v.error.message});}
  if(v.readyState>=2)answer();else{v.addEventListener('loadeddata',answer);v.addEventListener('error',answer);
  setTimeout(answer,15000);}})"""


@pytest.fixture(scope="module")
def pages(tmp_path_factory):
    out = tmp_path_factory.mktemp("browser")
    t = task()
    made = {}
    for drop in (True, False):
        tr = trial(drop)
        report = monitor_trial(t, [ExpectationDetector(t)], tr)
        folder = out / tr.name
        folder.mkdir()
        assert render(report, tr, folder) == []
        made[drop] = (folder / "report.html", report, tr)
    write_index([(made[True][1], "drop_01/report.html"), (made[False][1], "ok_01/report.html")], out)
    return out, made


@pytest.fixture(scope="module")
def browser():
    with Browser(width=1200, height=900) as b:
        yield b


def _click(browser: Browser, selector: str, fraction: float) -> None:
    """A real mouse click at ``fraction`` of the chart's plotting width (between its data-x0 and data-x1)."""
    box = browser.evaluate(f"""(function(){{var s=document.querySelector({selector!r});s.scrollIntoView();
      var r=s.getBoundingClientRect(),w=s.viewBox.baseVal.width;
      return {{x:r.left+(+s.dataset.x0+({fraction})*(s.dataset.x1-s.dataset.x0))/w*r.width,
               y:r.top+r.height*0.5}};}})()""")
    for kind in ("mousePressed", "mouseReleased"):
        browser.call("Input.dispatchMouseEvent", type=kind, x=box["x"], y=box["y"], button="left", clickCount=1)


@pytest.mark.parametrize("drop", [True, False])
def test_report_plays_its_video_and_the_timeline_seeks_it(pages, browser, drop):
    _, made = pages
    page, report, tr = made[drop]
    browser.errors.clear()
    browser.open(page)
    state = browser.evaluate(READY)
    assert state["error"] is None and state["ready"] >= 2
    fps = tr.fps
    assert state["duration"] == pytest.approx(tr.n_frames / fps, abs=1.5 / fps)
    # click the timeline at the failure's onset (nominal: at 3.8 s too): the video goes to that frame
    t0, t1 = float(tr.frame_times[0]), float(tr.frame_times[-1])
    target = 3.8
    _click(browser, "svg.seek[aria-label='action timeline']", (target - t0) / (t1 - t0))
    seeked = browser.evaluate("""new Promise(function(done){var v=document.getElementById('video');
      function answer(){requestAnimationFrame(function(){var l=document.querySelector(
        "svg[aria-label='action timeline'] .playhead");done({time:v.currentTime,x:+l.getAttribute('x1'),
        shown:l.getAttribute('visibility'),now:document.getElementById('now').textContent});});}
      if(v.seeking)v.addEventListener('seeked',answer,{once:true});else setTimeout(answer,300);})""")
    frame = round(target * fps)
    assert seeked["time"] == pytest.approx((frame + 0.5) / fps, abs=0.6 / fps)
    assert seeked["now"] == "t = 3.80 s" and seeked["shown"] == "visible"
    from taskmon.report.html import LEFT, RIGHT, WIDTH

    assert seeked["x"] == pytest.approx(LEFT + (target - t0) / (t1 - t0) * (WIDTH - LEFT - RIGHT), abs=3)
    if drop:  # the evidence plot of the failure seeks too, on its own window
        _click(browser, "figure.trace svg.seek", 0.5)
        assert browser.evaluate("new Promise(function(d){setTimeout(function(){"
                                "d(document.getElementById('video').currentTime)},400)})") > 2.4
    assert browser.errors == []


def test_index_sorts_and_filters(pages, browser):
    out, _ = pages
    browser.errors.clear()
    browser.open(out / "index.html")

    def trials() -> list[str]:
        return browser.evaluate("[].slice.call(document.querySelectorAll('#trials tbody tr')).filter(function(r){"
                                "return r.style.display!=='none';}).map(function(r){return r.cells[0].textContent;})")

    assert trials() == ["drop_01", "ok_01"]
    browser.evaluate("document.querySelectorAll('#trials th')[5].click()")  # confidence, ascending
    order = trials()
    browser.evaluate("document.querySelectorAll('#trials th')[5].click()")  # descending
    assert trials() == order[::-1] and sorted(order) == ["drop_01", "ok_01"]
    browser.evaluate("var s=document.getElementById('verdict');s.value='failed';"
                     "s.dispatchEvent(new Event('change'))")
    assert trials() == ["drop_01"]
    browser.evaluate("var s=document.getElementById('verdict');s.value='';s.dispatchEvent(new Event('change'));"
                     "var f=document.getElementById('filter');f.value='ok_';f.dispatchEvent(new Event('input'))")
    assert trials() == ["ok_01"] and browser.evaluate("document.getElementById('shown').textContent") == "1"
    assert browser.errors == []
