"""``era replay``: a self-contained page, checked as a file and in a real browser (Chromium)."""

from __future__ import annotations

import io
import json
import re
import time
from contextlib import contextmanager
from importlib import resources

import numpy as np
import pytest

from era.cli.main import main
from era.eval.recording import Recording
from era.eval.replay.page import render_page, write_replay


@pytest.fixture(scope="module")
def replay_dir(tiny_checkpoint, tmp_path_factory):
    """ERA (verified) and VPF on the same seed, run and recorded by the one-step form of ``era replay``."""
    out = tmp_path_factory.mktemp("replay") / "page"
    assert main(["replay", "--checkpoint", str(tiny_checkpoint[0]), "--methods", "era-verified,vpf", "--blocks", "medium",
                 "--episode", "0", "--max-steps", "200", "--out", str(out)]) == 0
    return out


def test_the_vendored_library_is_package_data_with_its_licence():
    vendor = resources.files("era.eval.replay") / "vendor"
    three = (vendor / "three.module.min.js").read_text(encoding="utf-8")
    assert three.lstrip().startswith("/**") and "@license" in three[:200] and "MIT" in three[:200]
    assert "MIT License" in (vendor / "three.LICENSE").read_text(encoding="utf-8")
    for name in ("template.html", "app.js"):
        assert (resources.files("era.eval.replay") / name).is_file()


def test_the_page_is_self_contained(replay_dir):
    html = (replay_dir / "replay.html").read_text(encoding="utf-8")
    marker = json.loads((replay_dir / "replay.json").read_text())
    assert marker["format"] == "era-replay" and [r["name"] for r in marker["runs"]] == ["era-verified", "vpf"]
    assert marker["page_bytes"] == len(html.encode())
    size = len(html.encode())
    print(f"replay.html: {size / 1e6:.2f} MB for {sum(r['steps'] for r in marker['runs'])} steps")
    assert size < 2.5e6
    # nothing is fetched: no external script, stylesheet, image or module
    assert not re.search(r"<(script|link|img|iframe)[^>]+(src|href)\s*=", html, re.I)
    assert not re.search(r"""(import\s*\(|from)\s*['"]https?:""", html)
    assert html.count("</script>") == 3  # data, three.js, the app
    recordings = sorted((replay_dir / "recordings").glob("*.npz"))
    assert [p.name for p in recordings] == ["era-verified_medium_000.npz", "vpf_medium_000.npz"]


def test_replay_from_recordings_and_refusals(replay_dir, tmp_path, capsys):
    recs = [str(p) for p in sorted((replay_dir / "recordings").glob("*.npz"))]
    out = tmp_path / "again"
    assert main(["replay", *recs, "--out", str(out)]) == 0
    assert (out / "replay.html").read_text(encoding="utf-8") == (replay_dir / "replay.html").read_text(encoding="utf-8")
    assert main(["replay", *recs, "--out", str(out)]) == 2  # its own earlier output: needs --force
    assert main(["replay", *recs, "--out", str(out), "--force"]) == 0
    assert main(["replay", "--out", str(tmp_path / "x")]) == 2  # neither recordings nor a checkpoint
    assert "--checkpoint" in capsys.readouterr().err
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"PK not a recording")
    assert main(["replay", str(bad), "--out", str(tmp_path / "y")]) == 2


def test_one_recording_and_a_scenario(tiny_checkpoint, tmp_path):
    scenario = tmp_path / "s.json"
    scenario.write_text(json.dumps({"start": [0, 0, 1.5], "goal": [20, 0, 1.5], "steps": 120,
                                    "intruders": [{"type": "drone", "position": [10, 0, 1.5], "velocity": [-2, 0, 0]}]}))
    out = tmp_path / "s"
    assert main(["replay", "--checkpoint", str(tiny_checkpoint[0]), "--methods", "era", "--scenario", str(scenario),
                 "--out", str(out)]) == 0
    rec = Recording.load(next((out / "recordings").glob("*.npz")))
    assert rec.meta["block"].startswith("scenario:") and rec.arrays["active"][0].sum() == 1
    html = render_page([rec])
    assert "era (seed" in html


def _pixels(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.float64)


@contextmanager
def _opened(chromium, path, problems: list[str]):
    """The replay page at ``path`` in headless Chromium, ready; console errors, page errors and any
    request off the machine are appended to ``problems``."""
    from playwright.sync_api import sync_playwright

    from conftest import BROWSER_ARGS

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, args=BROWSER_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 820})
            page.on("console", lambda m: problems.append(f"console {m.type}: {m.text}") if m.type == "error" else None)
            page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
            page.on("request", lambda r: problems.append(f"request: {r.url}")
                    if not r.url.startswith(("file:", "blob:", "data:")) else None)
            page.goto(path.as_uri())
            page.wait_for_function("window.eraReplay && window.eraReplay.ready", timeout=30_000)
            yield page
        finally:
            browser.close()


def test_the_page_in_a_real_browser(replay_dir, chromium, tmp_path):
    tic = time.perf_counter()
    problems: list[str] = []
    with _opened(chromium, replay_dir / "replay.html", problems) as page:
        state = page.evaluate("({runs: eraReplay.runs, steps: eraReplay.steps, rendered: eraReplay.rendered})")
        assert state["runs"] == ["era-verified", "vpf"] and state["steps"] > 10 and state["rendered"] >= 1

        # moving the slider moves the scene: a moving intruder's rendered sphere
        page.evaluate("eraReplay.setStep(0)")
        slots = page.evaluate("eraReplay.activeSlots(0, 0)")
        later = min(state["steps"], 40)
        moving = [s for s in slots if s in page.evaluate(f"eraReplay.activeSlots(0, {later})")]
        assert moving
        before = [page.evaluate(f"eraReplay.intruder(0, {s})") for s in moving]
        ego_before = page.evaluate("eraReplay.ego(0)")
        page.locator("#slider").fill(str(later))  # as a user drags it: an input event
        assert page.evaluate("eraReplay.step") == later
        after = [page.evaluate(f"eraReplay.intruder(0, {s})") for s in moving]
        assert all(a["visible"] for a in after)
        shift = max(np.hypot(a["x"] - b["x"], a["y"] - b["y"]) for a, b in zip(after, before))
        assert shift > 0.1
        ego_after = page.evaluate("eraReplay.ego(0)")
        assert np.hypot(ego_after["x"] - ego_before["x"], ego_after["y"] - ego_before["y"]) > 0.1

        # clicking a retrieved entry shows the scene stored with it
        steps = page.evaluate("eraReplay.retrievingSteps(0)")
        assert steps
        page.evaluate(f"eraReplay.setStep({steps[len(steps) // 2]})")
        rows = page.locator("#cands tbody tr")
        assert rows.count() == 5
        rows.nth(1).click()
        sel = page.evaluate("eraReplay.selected")
        assert sel["rank"] == 1 and sel["found"] and sel["source"] == "expert" and sel["events"] >= 1
        assert page.evaluate("eraReplay.ghosts") == sel["events"]
        assert "sel" in rows.nth(1).get_attribute("class")

        # the forecast column says what the check made of each entry, and the note what flew
        said = [page.locator("#cands tbody tr").nth(i).locator("td.check").inner_text() for i in range(5)]
        assert all(x == "flew" or x.startswith(("passed over", "predicted clearance")) or x == "–" for x in said)
        assert "Forecast check:" in page.locator("#candnote").inner_text()
        contact = page.evaluate("eraReplay.contactSteps(0)")
        assert contact  # the tiny ERA's proposals often head into something
        page.evaluate(f"eraReplay.setStep({contact[0]})")
        cells = [page.locator("#cands tbody tr").nth(i).locator("td.check").inner_text()
             for i in range(page.locator("#cands tbody tr").count())]
        assert any(x.startswith("passed over: contact with the") and " m in " in x for x in cells), cells

        # the other run (VPF: no retrieval) in focus, then back
        page.check("input[name=focus][value='1']")
        assert page.evaluate("eraReplay.focus") == 1 and page.locator("#cands tbody tr").count() == 0
        assert "retrieves nothing" in page.locator("#candnote").inner_text()
        page.check("input[name=focus][value='0']")

        # playback advances, the side-by-side layout renders
        page.click("#play")
        page.wait_for_function(f"eraReplay.step > {steps[len(steps) // 2]}", timeout=10_000)
        page.click("#play")
        assert not page.evaluate("eraReplay.playing")
        page.check("#side")
        page.wait_for_timeout(100)
        assert page.evaluate("eraReplay.layout") == "side"
        page.uncheck("#side")
        page.wait_for_timeout(100)

        # the 3-D view is drawn (not blank), and so is the whole page
        view = _pixels(page.locator("#view canvas").screenshot())
        assert view.std() > 8 and len(np.unique(view.reshape(-1, 3), axis=0)) > 50
        shot = tmp_path / "replay.png"
        page.screenshot(path=str(shot))
        assert _pixels(shot.read_bytes()).std() > 8
    assert not problems, problems
    print(f"browser test: {time.perf_counter() - tic:.1f} s")


@pytest.fixture(scope="module")
def tracked_page(tmp_path_factory):
    """The planner on a world model's belief beside the planner on the raw list (planner:cv), same seed, on one
    page."""
    from era.controllers.registry import make_controller
    from era.eval.config import BenchConfig
    from era.eval.protocol import make_episode
    from era.eval.recording import record_episode

    recordings = []
    for label, forecast in (("planner", "tracked"), ("planner:cv", "cv")):
        world, seed, kwargs = make_episode(BenchConfig(seed=8191, max_steps=120), "medium", 0)
        recordings.append(record_episode(world, make_controller("planner", forecast=forecast), seed,
                                         {"method": "planner", "label": label}, **kwargs)[1])
    return recordings, write_replay(recordings, tmp_path_factory.mktemp("tracked"))


def _embedded(html: str) -> tuple[dict, list[dict[str, np.ndarray]]]:
    """The page's data and, per run, its columns decoded from the blob (as app.js reads them)."""
    import base64
    import gzip

    data = json.loads(re.search(r'<script type="application/json" id="era-data">(.*?)</script>', html, re.S).group(1))
    blob = gzip.decompress(base64.b64decode(data["blob"]))
    columns = [{name: np.frombuffer(blob, "<" + c["dtype"], int(np.prod(c["shape"])), c["offset"]).reshape(c["shape"])
                for name, c in run["columns"].items()} for run in data["runs"]]
    return data, columns


def test_the_page_carries_the_world_models_belief(tracked_page):
    (tracked, planner), page = tracked_page
    data, (mine, plain) = _embedded(page.read_text(encoding="utf-8"))
    assert data["runs"][0]["meta"]["belief_times"] == tracked.meta["belief_times"]
    np.testing.assert_array_equal(mine["belief_path"], tracked.arrays["belief_path"])
    np.testing.assert_array_equal(mine["belief_offsets"], tracked.arrays["belief_offsets"])
    # each body's true slot, as the page numbers the slots it keeps, and how far its true path goes
    kept = np.array(data["runs"][0]["slots"])
    world = tracked.believed_slots()
    np.testing.assert_array_equal(np.where(mine["belief_slot"] >= 0, kept[mine["belief_slot"]], -1), world)
    np.testing.assert_array_equal(mine["belief_truth"], tracked.true_path_steps(world))
    assert not any(name.startswith("belief") for name in plain)  # the plain planner believes nothing
    size = page.stat().st_size
    print(f"replay.html with a belief: {size / 1e6:.2f} MB for {tracked.steps + planner.steps} steps")


def test_the_belief_layer_in_a_real_browser(tracked_page, chromium):
    (tracked, _), page_path = tracked_page
    problems: list[str] = []
    with _opened(chromium, page_path, problems) as page:
        steps = page.evaluate("eraReplay.beliefSteps(0)")
        t = steps[len(steps) // 2]
        page.evaluate(f"eraReplay.setStep({t})")
        shown = page.evaluate("eraReplay.belief(0)")
        assert shown["shown"] and shown["bodies"] == len(tracked.beliefs_at(t)) and shown["matched"] >= 1
        assert shown["objects"] > 3 * shown["bodies"]  # a body, its forecast and its points at least
        ego = tracked.arrays["ego_pos"][t]
        np.testing.assert_allclose(shown["rows"][0]["at"], ego + tracked.arrays["belief_rel_pos"][
            tracked.arrays["belief_offsets"][t]], atol=1e-4)  # at ego_pos[t] + rel_pos: the state the decision saw
        assert page.locator("#belief-table tbody tr").count() == shown["bodies"]
        on = _pixels(page.locator("#view canvas").screenshot())
        page.uncheck("#belief")  # the toggle hides the layer
        page.wait_for_timeout(100)
        assert page.evaluate("eraReplay.belief(0)")["objects"] == 0
        off = _pixels(page.locator("#view canvas").screenshot())
        assert np.abs(on - off).max() > 50
        page.check("#belief")
        page.check("input[name=focus][value='1']")  # the plain planner: no world model
        assert "keeps no world model" in page.locator("#beliefnote").inner_text()
        # overlay: the focused run's belief only (the view redraws on its next frame, later under load)
        page.wait_for_function("!eraReplay.belief(0).shown", timeout=10_000)
    assert not problems, problems


def test_write_replay_refuses_nothing_to_show(tmp_path):
    from era.errors import InputError

    with pytest.raises(InputError, match="recordings"):
        write_replay([], tmp_path)
