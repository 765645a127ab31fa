"""The web dashboard in a real headless Chromium (Debian's ``chromium``, driven by Playwright) against the
real system; this module drives cart3.  A screenshot is kept as ``tests/artifacts/dashboard.png``.
"""

from __future__ import annotations

import hashlib
import math
import shutil
import tempfile
import time
from pathlib import Path

import pytest

from clients.dashboard import FILES, STATIC_DIR
from clients.sdk import Conflict, GoalMode, GoalState
from harness import wait_until
from harness.floor import clear_goal

pytestmark = pytest.mark.system

CHROMIUM = "/usr/bin/chromium"
ARTIFACTS = Path(__file__).resolve().parents[2] / "tests" / "artifacts"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
VIEWPORT = {"width": 1400, "height": 900}



@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    if not Path(CHROMIUM).exists():
        pytest.fail(f"{CHROMIUM} is missing: install Debian's chromium (make system-deps)")

    profiles = []

    def new_context():
        profiles.append(tempfile.mkdtemp(prefix="refcart-chromium-"))
        return pw.chromium.launch_persistent_context(profiles[-1], executable_path=CHROMIUM, headless=True,
                                                     args=CHROMIUM_ARGS, viewport=VIEWPORT)

    with sync_playwright() as pw:
        yield new_context
    for p in profiles:
        shutil.rmtree(p, ignore_errors=True)


def _open(ctx, url: str):
    page = ctx.new_page()
    problems: list[str] = []
    page.on("console", lambda m: m.type == "error" and problems.append(f"console error: {m.text}"))
    page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
    page.goto(url)
    return page, problems


def _canvas_hash(page) -> str:
    data = page.evaluate("() => document.querySelector('#map').toDataURL()")
    return hashlib.sha1(data.encode()).hexdigest()


def _dom_pose(page, robot: str) -> tuple[float, float, float]:
    row = page.locator(f'#robots tr[data-robot="{robot}"]')
    return tuple(float(row.locator(c).inner_text()) for c in (".pose-x", ".pose-y", ".pose-theta"))


def _end_goal(api, goal_id: str) -> None:
    """Cancel a goal the test no longer needs, so that the next test finds its cart standing.

    A short goal may have ended on its own before (the browser's waits take their time on a loaded
    machine): the service then answers 409 ``GOAL_NOT_ACTIVE``, and the goal is indeed terminal."""
    try:
        api.cancel(goal_id)
    except Conflict as exc:
        assert exc.reason == "GOAL_NOT_ACTIVE", exc
        assert GoalState(api.get_goal(goal_id).state).terminal, api.get_goal(goal_id)


def _drag(page, x0: float, y0: float, dx: float, dy: float) -> None:
    """Press at (x0, y0) [px] on the page, drag by (dx, dy) [px] in two moves, release: a dragged goal."""
    page.mouse.move(x0, y0)
    page.mouse.down()
    page.mouse.move(x0 + 0.5 * dx, y0 + 0.5 * dy, steps=4)
    page.mouse.move(x0 + dx, y0 + dy, steps=4)
    page.mouse.up()


def _page_took_cart3_goal(page) -> None:
    """The page says what became of the goal it posted for cart3: accepted, or waiting for traffic."""
    page.wait_for_function(
        "() => /(accepted|waiting) for cart3|HTTP \\d+/.test(document.querySelector('#message').textContent)",
        timeout=30000)
    said = page.locator("#message").inner_text()
    assert "accepted for cart3" in said or "waiting for cart3" in said, said


def test_static_files_are_served_at_root(system):
    import httpx

    assert all((STATIC_DIR / f).is_file() for f in FILES)
    for name in FILES:
        r = httpx.get(f"{system.url}/{name}", timeout=10)
        assert r.status_code == 200 and r.content == (STATIC_DIR / name).read_bytes()
    root = httpx.get(system.url + "/", timeout=10)
    assert root.status_code == 200 and "<canvas id=\"map\"" in root.text
    assert "http://" not in (STATIC_DIR / "index.html").read_text().replace("http://www.w3.org", "")


def test_dashboard_live_map_drag_goal_and_screenshot(system, browser):
    ctx = browser()
    page, problems = _open(ctx, f"{system.url}/#token={system.token}")  # the link `refcart up` prints
    page.wait_for_selector('#robots tr[data-robot="cart4"]', timeout=15000)
    assert "token=" not in page.url  # the token moved to localStorage
    assert page.evaluate("() => localStorage.getItem('refcart.token')") == system.token
    # the live feed is the WebSocket, opened with a one-time ticket (no token in its URL)
    page.wait_for_function("() => window.refcart.liveMode === 'websocket' && window.refcart.messages > 0",
                           timeout=15000)
    page.select_option("#robot-select", "cart3")

    # A planned path for cart3: the page shows it, its reference ghost, and the cart moving.
    with system.api() as api:
        # reversing penalised: a path with a cusp (forward_first would loop round forward)
        goal = api.send_goal("cart3", (1.2, 2.3, math.pi), GoalMode.PATH, tolerance=(0.05, 0.1),
                             reversing="penalised")
    before_pose, before_canvas = _dom_pose(page, "cart3"), _canvas_hash(page)
    with system.api() as api:
        wait_until(lambda: api.get_goal(goal.id).state is not GoalState.WAITING, 20,
                       message=lambda: f"goal still waiting: {api.get_goal(goal.id)}")
    page.wait_for_function(
        "id => { const t = window.refcart.trajectories.get(id); return t && t.x && t.x.length > 1; }",
        arg=goal.id, timeout=15000)
    # Turning around within 1.2 m with reversing penalised is a reversal: the page found the cusp.
    cusps = page.evaluate("id => window.refcart.trajectories.get(id).cusps", goal.id)
    with system.api() as api:
        assert cusps and cusps == api.trajectory(goal.id).cusps
    deadline = time.monotonic() + 20
    moved = 0.0
    while time.monotonic() < deadline and moved < 0.1:
        time.sleep(0.3)
        pose = _dom_pose(page, "cart3")
        moved = math.hypot(pose[0] - before_pose[0], pose[1] - before_pose[1])
    assert moved >= 0.1, f"cart3 did not move on the page ({before_pose} -> {pose})"
    assert _canvas_hash(page) != before_canvas
    with system.api() as api:  # the page shows the pose the service reports
        truth = api.robot("cart3").pose
    shown = _dom_pose(page, "cart3")
    # Same cart, same place: within what it drives (<= 0.6 m/s) between two refreshes of a loaded page.
    assert math.hypot(shown[0] - truth[0], shown[1] - truth[1]) < 0.45
    assert page.locator(f'#goals tr[data-goal="{goal.id}"]').count() == 1
    page.wait_for_function("() => (window.refcart.history.get('cart3') || []).length > 10", timeout=10000)
    time.sleep(1.5)  # let the plots fill a little for the picture
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "dashboard.png"), full_page=True)

    # Click and drag: press at the goal position, release toward the heading (45 degrees up-right). The
    # press is away from cart3's path: a press on a cart selects it instead of starting a goal.
    page.select_option("#mode-select", "park")
    box = page.locator("#map").bounding_box()
    sx, sy = page.evaluate("() => window.refcart.toScreen(1.0, 1.5)")
    x0, y0 = box["x"] + sx, box["y"] + sy
    _drag(page, x0, y0, 60.0, -60.0)
    # the page says what became of the goal: accepted, or waiting for traffic (then scheduled shortly)
    _page_took_cart3_goal(page)
    with system.api() as api:
        newest = api.list_goals(robot="cart3", limit=1).items[0]
        wait_until(lambda: api.get_goal(newest.id).state is not GoalState.WAITING, 60,
                   message=lambda: f"park goal still waiting: {api.get_goal(newest.id)}")
        old = api.get_goal(goal.id)
    assert newest.id != goal.id and newest.mode is GoalMode.PARK
    assert math.hypot(newest.pose[0] - 1.0, newest.pose[1] - 1.5) < 0.05
    assert abs(newest.pose[2] - math.pi / 4) < 0.05
    # the drag's goal preempted the path goal, unless a loaded machine let that one end before the drag
    ended_first = old.state == "succeeded" and old.finished_at <= newest.created_at
    assert old.state == "preempted" or ended_first, old
    page.wait_for_selector(f'#goals tr[data-goal="{newest.id}"] button[data-cancel]', timeout=5000)

    # The cancel button of the goal list cancels it through the API.
    page.click(f'#goals tr[data-goal="{newest.id}"] button[data-cancel]')
    with system.api() as api:
        assert api.wait(newest.id, timeout=15).state == "canceled"
    page.wait_for_selector(f'#goals tr[data-goal="{newest.id}"][data-state="canceled"]', timeout=10000)
    assert problems == []
    ctx.close()


def test_dashboard_asks_for_a_token_then_uses_it(system, browser):
    ctx = browser()
    page, _ = _open(ctx, system.url + "/")  # no token: the read routes answer 401
    page.wait_for_selector('#conn[data-state="auth"]', timeout=15000)
    assert "401" in page.locator("#message").inner_text()
    page.fill("#token", system.token)
    page.click("#token-form button")
    page.wait_for_selector('#conn[data-state="ok"]', timeout=15000)
    page.wait_for_selector('#robots tr[data-robot="cart1"]', timeout=15000)
    page.reload()  # kept in localStorage
    page.wait_for_selector('#conn[data-state="ok"]', timeout=15000)
    assert page.input_value("#token") == system.token
    ctx.close()


def test_dashboard_over_server_sent_events(system, browser):
    """``?live=sse``: the live plots are fed by the per-robot SSE streams instead of the WebSocket."""
    ctx = browser()
    page, problems = _open(ctx, f"{system.url}/?live=sse#token={system.token}")
    page.wait_for_selector('#robots tr[data-robot="cart3"]', timeout=15000)
    page.select_option("#robot-select", "cart3")
    page.wait_for_function("() => window.refcart.liveMode === 'sse'", timeout=15000)
    with system.api() as api:
        x, y, _ = clear_goal(api, "cart3", [(0.3, -0.2), (0.3, 0.2), (-0.3, 0.2), (-0.3, -0.2), (0.4, 0.0)])
        goal = api.point("cart3", (x, y), tolerance=(0.05, 0.1))
    page.wait_for_function(
        "id => (window.refcart.history.get('cart3') || []).length > 5"
        " && window.refcart.live.get('cart3').goal_id === id", arg=goal.id, timeout=15000)
    assert page.locator("#live").inner_text() == "live: sse"
    with system.api() as api:
        _end_goal(api, goal.id)
    assert problems == []
    ctx.close()


def test_goal_form_sends_reversing_and_timing_with_path_goals(system, browser):
    """The reversing and timing selects go with a dragged path goal (and are disabled for the other modes):
    in the posted body and in the goal's record."""
    ctx = browser()
    page, problems = _open(ctx, f"{system.url}/#token={system.token}")
    page.wait_for_selector('#robots tr[data-robot="cart3"]', timeout=15000)
    page.select_option("#robot-select", "cart3")
    page.select_option("#mode-select", "park")
    assert page.is_disabled("#reverse-select") and page.is_disabled("#timing-select")
    page.select_option("#mode-select", "path")
    assert page.is_enabled("#reverse-select") and page.is_enabled("#timing-select")
    assert page.input_value("#reverse-select") == "quickest"  # the service's defaults
    assert page.input_value("#timing-select") == "cc"
    page.select_option("#reverse-select", "allowed")
    page.select_option("#timing-select", "rs_exact")
    with system.api() as api:
        x, y, _ = clear_goal(api, "cart3", [(-0.8, 0.0), (0.0, 0.8), (-0.8, 0.6), (0.0, -0.8)])
    box = page.locator("#map").bounding_box()
    sx, sy = page.evaluate("([x, y]) => window.refcart.toScreen(x, y)", [x, y])
    x0, y0 = box["x"] + sx, box["y"] + sy
    with page.expect_request(lambda r: r.method == "POST" and r.url.endswith("/v1/robots/cart3/goals")) as rq:
        _drag(page, x0, y0, 60.0, 0.0)  # heading 0
    body = rq.value.post_data_json
    assert (body["mode"], body["reversing"], body["timing"]) == ("path", "allowed", "rs_exact"), body
    _page_took_cart3_goal(page)
    with system.api() as api:
        newest = api.list_goals(robot="cart3", limit=1).items[0]
        assert newest.planning == {"timing": "rs_exact", "reversing": "allowed", "reverse_penalty": None,
                                   "cusp_penalty": None}, newest.trajectory
        _end_goal(api, newest.id)
    assert problems == []
    ctx.close()


def test_shift_clicks_add_vias_to_the_next_path_goal(system, browser):
    """Two shift-clicks on the map, then a dragged goal: the posted body carries the two vias in order
    (position only), the goal's record says where its reference passes them, and the next goal has none."""
    ctx = browser()
    page, problems = _open(ctx, f"{system.url}/#token={system.token}")
    page.wait_for_selector('#robots tr[data-robot="cart3"]', timeout=15000)
    page.select_option("#robot-select", "cart3")
    page.select_option("#mode-select", "path")
    with system.api() as api:
        here = api.robot("cart3").pose
        x, y, _ = clear_goal(api, "cart3", [(-1.2, 0.0), (0.0, 1.2), (-1.2, 0.6), (0.0, -1.2)])
    vias = [(here[0] + (x - here[0]) * f, here[1] + (y - here[1]) * f) for f in (1 / 3, 2 / 3)]
    box = page.locator("#map").bounding_box()

    def screen(wx: float, wy: float) -> tuple[float, float]:
        sx, sy = page.evaluate("([x, y]) => window.refcart.toScreen(x, y)", [wx, wy])
        return box["x"] + sx, box["y"] + sy

    for vx, vy in vias:
        page.keyboard.down("Shift")
        page.mouse.click(*screen(vx, vy))
        page.keyboard.up("Shift")
    page.wait_for_function("() => window.refcart.vias.length === 2", timeout=5000)
    assert "2 vias for the next path goal" in page.locator("#message").inner_text()
    x0, y0 = screen(x, y)
    with page.expect_request(lambda r: r.method == "POST" and r.url.endswith("/v1/robots/cart3/goals")) as rq:
        _drag(page, x0, y0, 60.0, 0.0)  # heading 0
    body = rq.value.post_data_json
    px = 1.0 / page.evaluate("() => window.refcart.view.scale")  # [m] one pixel
    assert len(body["via"]) == 2, body
    for got, want in zip(body["via"], vias, strict=True):
        assert len(got) == 2 and math.dist(got, want) < 2 * px, (got, want)
    _page_took_cart3_goal(page)
    assert "through 2 vias" in page.locator("#message").inner_text()
    page.wait_for_function("() => window.refcart.vias.length === 0", timeout=5000)  # used up
    with system.api() as api:
        newest = api.list_goals(robot="cart3", limit=1).items[0]
        assert [v["pose"] for v in newest.via] == body["via"], newest.trajectory
        _end_goal(api, newest.id)
        # cart3 back where it stood (the next tests plan around it there)
        back = api.send_goal("cart3", here, GoalMode.PATH)
        assert api.wait(back.id, timeout=90.0).state == GoalState.SUCCEEDED
    # positive control of the clearing: a shift-click, then Esc, leaves no via for the next goal
    page.keyboard.down("Shift")
    page.mouse.click(*screen(*vias[0]))
    page.keyboard.up("Shift")
    page.wait_for_function("() => window.refcart.vias.length === 1", timeout=5000)
    page.focus("#map")
    page.keyboard.press("Escape")
    page.wait_for_function("() => window.refcart.vias.length === 0", timeout=5000)
    assert problems == []
    ctx.close()


def _pixels(page, points) -> list[list[int]]:
    """RGBA of the map canvas at world points [(x, y)] [m]."""
    return page.evaluate(
        """(pts) => { const g = document.querySelector('#map').getContext('2d');
        const d = window.devicePixelRatio || 1;
        return pts.map(([x, y]) => { const [px, py] = window.refcart.toScreen(x, y);
          return Array.from(g.getImageData(Math.round(px * d), Math.round(py * d), 1, 1).data); }); }""",
        [list(p) for p in points])


def test_dashboard_draws_the_other_carts_reservations_and_a_waiting_cart(system, browser):
    """cart1 crawls 4 m ahead (v_max 0.04 m/s); cart2's goal lies on that way, which cart1 clears only
    after more than the 60 s horizon: it waits (TRAFFIC).  With cart2 selected the page draws cart1's
    reservation from GET /v1/traffic (the pixels beside cart1's path line change with the traffic toggle)
    and shows cart2 waiting, on the map and in the robot table."""
    ctx = browser()
    page, problems = _open(ctx, f"{system.url}/#token={system.token}")
    page.wait_for_selector('#robots tr[data-robot="cart2"]', timeout=15000)
    page.select_option("#robot-select", "cart2")
    with system.api() as api:
        here = api.robot("cart1").pose
        crawl = api.send_goal("cart1", (here[0] + 4.0, here[1], 0.0), GoalMode.PATH, limits={"v_max": 0.04})
        # the premise, through the API: cart1's crawl is reserved (it may first wait for an idle cart to make
        # way) before cart2's goal on its way is posted, so that goal can only wait
        wait_until(lambda: api.get_goal(crawl.id).state in (GoalState.ACCEPTED, GoalState.EXECUTING), 60.0,
                   0.2, message=lambda: f"cart1's crawl: {api.get_goal(crawl.id)}")
        blocked = api.send_goal("cart2", (here[0] + 3.0, here[1], 0.0), GoalMode.PATH)
        assert blocked.state is GoalState.WAITING, blocked
    try:
        page.wait_for_function(
            "() => window.refcart.drawnTraffic.moving.includes('cart1')"
            " && window.refcart.drawnTraffic.waiting.includes('cart2')", timeout=15000)
        page.wait_for_selector('#robots tr[data-robot="cart2"] .state[data-state="waiting"]', timeout=10000)
        # whom it waits for: in the robot table, and the wait-for edge on the map
        # (the table is redrawn on every update: between two, the cell may be another state's for a moment)
        page.wait_for_function(
            "() => (document.querySelector('#robots tr[data-robot=\"cart2\"] .state[data-state=\"waiting\"]')"
            "?.textContent ?? '').includes('waiting for cart1')"
            " && window.refcart.drawnTraffic.edges.includes('cart2>cart1')", timeout=10000)
        assert not page.evaluate("() => window.refcart.drawnTraffic.reservations.includes('cart2')")
        with system.api() as api:
            tr = api.trajectory(crawl.id)
        beside = []  # 0.2 m beside cart1's path, along its middle: inside its reserved band, off its line
        n = len(tr.x)
        for i in range(n // 5, 4 * n // 5, max(1, (3 * n // 5) // 15)):
            dx, dy = tr.x[i + 1] - tr.x[i - 1], tr.y[i + 1] - tr.y[i - 1]
            norm = math.hypot(dx, dy) or 1.0
            beside.append((tr.x[i] - 0.2 * dy / norm, tr.y[i] + 0.2 * dx / norm))
        on = _pixels(page, beside)
        page.uncheck("#traffic-toggle")
        page.wait_for_function("() => window.refcart.drawnTraffic.reservations.length === 0", timeout=5000)
        time.sleep(0.2)  # a few frames
        off = _pixels(page, beside)
        tinted = sum(a[3] > b[3] for a, b in zip(on, off, strict=True))  # drawn with the reservation only
        assert len(beside) >= 10 and tinted >= 0.7 * len(beside), (on, off)
        page.check("#traffic-toggle")
        page.wait_for_function("() => window.refcart.drawnTraffic.reservations.includes('cart1')",
                               timeout=5000)
        assert problems == []
    finally:
        with system.api() as api:
            _end_goal(api, blocked.id)
            _end_goal(api, crawl.id)
    ctx.close()


def _pgm(path: Path) -> tuple[int, int, bytes]:
    data = path.read_bytes()
    fields = []
    i = 2
    while len(fields) < 3:
        while data[i:i + 1].isspace():
            i += 1
        j = i
        while not data[j:j + 1].isspace():
            j += 1
        fields.append(int(data[i:j]))
        i = j
    w, h, _ = fields
    return w, h, data[i + 1:i + 1 + w * h]


def test_ros_map_is_uploaded_and_drawn(system, browser):
    """A ROS map_server map (YAML + PGM) sent with the SDK: the page draws its occupied cells."""
    import yaml

    maps = Path(__file__).resolve().parents[2] / "examples" / "maps"
    meta = yaml.safe_load((maps / "room.yaml").read_text())
    w, h, pixels = _pgm(maps / meta["image"])
    res, (ox, oy, _) = meta["resolution"], meta["origin"]

    def world(k: int) -> tuple[float, float]:  # centre of pixel k (row 0 at the top)
        row, col = divmod(k, w)
        return ox + (col + 0.5) * res, oy + (h - row - 0.5) * res

    def interior(k: int) -> bool:
        row, col = divmod(k, w)
        return 3 <= row < h - 3 and 3 <= col < w - 3 and all(
            pixels[(row + dr) * w + col + dc] == pixels[k] for dr in (-2, 0, 2) for dc in (-2, 0, 2))

    occupied = next(k for k in range(w * h) if pixels[k] == 0 and interior(k))
    free = next(k for k in range(w * h) if pixels[k] >= 254 and interior(k))
    with system.api() as api:
        info = api.put_ros_map((maps / "room.yaml").read_text(), (maps / meta["image"]).read_bytes())
        assert info.format == "ros"
        assert info.bounds == pytest.approx((ox, oy, ox + w * res, oy + h * res))
    ctx = browser()
    try:
        page, problems = _open(ctx, f"{system.url}/?token={system.token}")
        page.wait_for_function("() => window.refcart.map && window.refcart.map.image !== null", timeout=15000)
        page.wait_for_timeout(300)  # a frame drawn with the image

        def lightness(k: int) -> float:
            return page.evaluate(
                """([x, y]) => { const c = document.querySelector('#map'); const d = devicePixelRatio;
                     const [px, py] = window.refcart.toScreen(x, y);
                     const g = c.getContext('2d');
                     const v = g.getImageData(Math.round(px * d), Math.round(py * d), 1, 1).data;
                     const a = v[3] / 255;  // over the page's light background
                     return (1 - a) * 255 + a * (v[0] + v[1] + v[2]) / 3; }""", list(world(k)))

        assert lightness(occupied) < lightness(free) - 40
        page.screenshot(path=str(ARTIFACTS / "dashboard-ros-map.png"))
        assert problems == []
    finally:
        ctx.close()
        with system.api() as api:
            api.put_map(system.map)
