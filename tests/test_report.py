"""The HTML report (baselines.report): self-contained, the md's tables, and a replay player that
plays and scrubs. The player's JavaScript runs under node with a stub DOM (canvas calls recorded);
a real-browser check runs where a chromium and playwright are installed (nothing is downloaded)."""

from __future__ import annotations

import json
import re
import shutil
import subprocess

import numpy as np
import pytest

from baselines import leaderboard, report


def test_markdown_tables_become_html_tables_escaped():
    md = "## approach-2\n\n| rank | policy | error [m] |\n|---|---|---|\n| 1 | `feedback` | 5.2 [4.9, 5.6] |\n| ✗ | <x> | 9 |\n"
    out = report.markdown_to_html(md)
    assert out.startswith("<h2>approach-2</h2>")
    assert out.count("<tr>") == 3 and out.count("<th>") == 3 and "---" not in out
    assert "<td><code>feedback</code></td>" in out and "<td>&lt;x&gt;</td>" in out


def test_wrapped_lines_are_one_paragraph_items_and_notes_apart():
    md = "How to *read*\na table, wrapped.\n\n- note: `a` skipped\n- note: `b` skipped\n> small\n> sample\nafter"
    out = report.markdown_to_html(md).split("\n")
    assert out == [
        "<p>How to <em>read</em> a table, wrapped.</p>",
        "<p>- note: <code>a</code> skipped</p>",
        "<p>- note: <code>b</code> skipped</p>",
        '<p class="note">small sample</p>',
        "<p>after</p>",
    ]


def test_replay_data_subsamples_and_rounds():
    T = 1501
    t = np.arange(T, dtype=float)
    tracks = {
        "uav": np.stack([np.stack([t, -t], 1), np.stack([2 * t, t], 1)], 1) + 0.4,
        "truth": np.stack([t, t], 1),
        "estimate": np.stack([t + 10.6, t], 1),
    }
    d = report.replay_data(tracks, dt=1.0, standoff=15_000.0)
    assert len(d["t"]) == report.REPLAY_FRAMES and d["t"][0] == 0 and d["t"][-1] == 1500
    k = 100
    step = int(d["t"][k])
    assert d["uav"][k] == [[step, -step], [2 * step, step]] and d["estimate"][k] == [step + 11, step]
    assert d["standoff"] == 15_000.0


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    leaderboard.main(
        ["--task", "approach-2", "--policies", "feedback", "lgvf", "--episodes", "2", "--set", "horizon=120",
         "--backend", "serial", "--no-progress", "--out", str(out)]
    )  # fmt: skip
    return out, (out / "leaderboard.html").read_text()


def test_page_is_self_contained_and_of_the_same_run(page):
    out, text = page
    rec = leaderboard.read_outputs(out)
    assert f'<meta name="run-id" content="{rec["run_id"]}">' in text
    srcs = re.findall(r'src="([^"]*)"', text)
    assert srcs and all(s.startswith("data:image/png;base64,") for s in srcs)  # no file the page needs
    assert "http://" not in text and "https://" not in text  # nothing fetched
    # every table of the md is on the page, row for row
    md = (out / "leaderboard.md").read_text()
    md_rows = [line for line in md.splitlines() if line.startswith("|") and not re.fullmatch(r"[|:\- ]+", line)]
    assert text.count("<tr>") == len(md_rows)
    players = re.findall(
        r'<div class="replay" data-policy="([^"]+)">.*?<script type="application/json">(.*?)</script>', text
    )
    assert sorted(p for p, _ in players) == ["feedback", "lgvf"]
    for _, payload in players:
        d = json.loads(payload)
        assert d["t"][0] == 0 and d["t"][-1] == 120 and len(d["uav"][0]) == 2 and d["standoff"] == 15_000.0


NODE_HARNESS = r"""
const P = require(process.argv[2]);
const r = JSON.parse(require("fs").readFileSync(process.argv[3], "utf8"));
// the pure functions
const b = P.bounds(r);
const all = [...r.truth, ...r.uav.flat()];
const inside = all.every(p => p[0] >= b.x0 && p[0] <= b.x0 + b.size && p[1] >= b.y0 && p[1] <= b.y0 + b.size);
const corner = P.project(b, 360, 360, [b.x0, b.y0]);
// the DOM glue with stubs: a canvas that records arcs, a button, a slider and a label
const calls = [];
const ctx = new Proxy({}, {get: (t, k) => k === "canvas" ? {width: 360, height: 360} :
  (k in t ? t[k] : (...a) => { calls.push(k); }), set: (t, k, v) => { t[k] = v; return true; }});
const el = {dataset: {}, q: {}};
el.q.script = {textContent: JSON.stringify(r)};
el.q.canvas = {getContext: () => ctx};
el.q.input = {value: 0, max: 0};
el.q.button = {textContent: "play"};
el.q.span = {textContent: ""};
el.querySelector = (s) => el.q[s];
let tick = null;
global.setInterval = (f) => { tick = f; return 1; };
global.clearInterval = () => { tick = null; };
global.document = {querySelectorAll: () => [el]};
delete require.cache[require.resolve(process.argv[2])];
require(process.argv[2]);  // runs player(el) on the stub page
const first = {frame: +el.dataset.frame, label: el.q.span.textContent, arcs: calls.filter(c => c === "arc").length};
el.q.button.onclick();               // play
for (let i = 0; i < 5; i++) tick();
const played = {frame: +el.dataset.frame, button: el.q.button.textContent};
el.q.button.onclick();               // pause
el.q.input.value = 7; el.q.input.oninput();  // scrub
const scrubbed = {frame: +el.dataset.frame, label: el.q.span.textContent, max: +el.q.input.max};
console.log(JSON.stringify({inside, corner, texts: r.t.map((_, k) => P.frameText(r, k)), first, played, scrubbed}));
"""


@pytest.mark.skipif(shutil.which("node") is None, reason="node is not installed: the player's JavaScript is not run")
def test_player_plays_and_scrubs_under_node(page, tmp_path):
    _, text = page
    js = tmp_path / "player.js"
    js.write_text(report.player_script())
    payload = re.search(r'<script type="application/json">(.*?)</script>', text).group(1)
    data = tmp_path / "replay.json"
    data.write_text(payload)
    harness = tmp_path / "harness.js"
    harness.write_text(NODE_HARNESS)
    r = subprocess.run(["node", str(harness), str(js), str(data)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    d = json.loads(payload)
    assert res["inside"] and res["corner"] == [0, 360]
    # the readout against the same error computed here
    for k in (0, len(d["t"]) // 2, len(d["t"]) - 1):
        err = float(np.hypot(*(np.subtract(d["estimate"][k], d["truth"][k]))))
        shown = f"{err:.0f} m" if err < 1000 else f"{err / 1000:.2f} km"
        assert res["texts"][k] == f"t = {round(d['t'][k])} s, error {shown}"
    assert res["first"]["frame"] == 0 and res["first"]["arcs"] >= 4 and res["first"]["label"] == res["texts"][0]
    assert res["played"] == {"frame": 5, "button": "pause"}
    assert res["scrubbed"]["frame"] == 7 and res["scrubbed"]["label"] == res["texts"][7]
    assert res["scrubbed"]["max"] == len(d["t"]) - 1


#: Chromium's switches for a test: no sandbox (CI runs as root), and nothing that reaches the
#: network on its own (updates, sync, field trials); playwright gives it a fresh profile
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def _browser() -> tuple[str | None, str]:
    """(the chromium to drive, "") or (None, why the browser test cannot run here)."""
    chromium = next(
        (shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome") if shutil.which(n)), None
    )
    if chromium is None:
        return None, "no chromium on PATH (Debian: apt-get install chromium; `make test-browser`)"
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return None, "playwright is not installed (pip install -e '.[browser]'; `make test-browser`)"
    return chromium, ""


@pytest.mark.skipif(_browser()[0] is None, reason=f"browser test skipped: {_browser()[1]}; nothing is downloaded")
def test_page_renders_in_a_real_browser_and_a_replay_advances(page, tmp_path):
    """Chromium (Debian's, driven by playwright; never a downloaded build) opens the page from
    disk: no console error, every table and image there, and the first replay, played, moves its
    frame, slider, readout and canvas on. The screenshot goes to the test's tmp dir."""
    from playwright.sync_api import sync_playwright

    out, text = page
    errors = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=_browser()[0], args=CHROMIUM_ARGS, timeout=120_000)
        try:
            tab = browser.new_page(viewport={"width": 1280, "height": 900})
            tab.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            tab.on("pageerror", lambda e: errors.append(str(e)))
            tab.on("requestfailed", lambda r: errors.append(f"request failed: {r.url}"))
            tab.goto((out / "leaderboard.html").as_uri(), wait_until="load")
            assert tab.locator("table").count() == text.count("<table>") > 0
            # every embedded figure decoded (a broken data URI has naturalWidth 0)
            widths = tab.eval_on_selector_all("img", "els => els.map(e => e.naturalWidth)")
            assert widths and min(widths) > 0, widths
            first = tab.locator(".replay").first
            assert first.get_attribute("data-frame") == "0"
            before = {
                "label": first.locator("span").text_content(),
                "canvas": first.locator("canvas").evaluate("c => c.toDataURL()"),
            }
            first.locator("button").click()
            tab.wait_for_function("el => +el.dataset.frame >= 5", arg=first.element_handle(), timeout=30_000)
            first.locator("button").click()  # pause, so the frame read below is the one drawn
            frame = int(first.get_attribute("data-frame"))
            assert frame >= 5 and first.locator("button").text_content() == "play"
            assert int(first.locator("input").input_value()) == frame
            assert first.locator("span").text_content() != before["label"]
            assert first.locator("canvas").evaluate("c => c.toDataURL()") != before["canvas"]
            shot = tmp_path / "report.png"
            tab.screenshot(path=str(shot), full_page=True)
            assert shot.stat().st_size > 10_000
        finally:
            browser.close()
    assert not errors, errors
