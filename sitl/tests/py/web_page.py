#!/usr/bin/env python3
"""The operator's page in a real headless Chromium (selenium and Debian's chromium-driver;
scripts/setup-browser installs them) against `mavarm-sitl serve` + `mavarm run` (the Bravo 7
over UDP, config/sitl-udp.toml with [web] on a free loopback port), judged on the simulator's
truth and on the API:

  load      the page loads and shows the arm's state (STANDBY) and its joints
  refused   Stow while STANDBY: the page shows the guard's reason ("enable it first")
  enable    Enable: the page and GET /api/state say HOLD (outputs on)
  stow      Stow: the page and the API say ACTIVE; the true joints move; when it is done
            (HOLD) and the arm still, the page's joint positions are the truth's (within 0.05 rad)
  stop      a joint move from the page, and while the true joints move, PROTECTIVE STOP: the
            page and the API say FAULT with ESTOP; the true joint speeds fall below 0.05 rad/s
            and the arm stays there
  view3d    the 3D view drew (a canvas) or says why not
Screenshots go to --out: 01-loaded (STANDBY), 02-refused (the reason), 03-enabled (HOLD),
04-stowed (the arm folded), 05-stopped (FAULT, ESTOP). Prints one JSON summary: every
check, the WebSocket's state rate measured in the page, the page's size; exits 1 if a check
failed, 2 if the rig would not start.

Usage: web_page.py --bin-dir target/debug --out DIR
"""
import argparse
import json
import math
import os
import shutil
import socket
import sys
import tempfile
import time
import urllib.request

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import pilot_wrong as pw  # noqa: E402  (the rig: simulator and controller on free ports)

from selenium import webdriver  # noqa: E402
from selenium.webdriver.chrome.service import Service  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402

# the machine's closed network refuses Chromium's background connections: none are tried
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                  "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync",
                  "--disable-dev-shm-usage", "--window-size=1400,1100",
                  # WebGL on the CPU for the 3D view (--disable-gpu leaves no other)
                  "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]


def web_config(port):
    def config(arm, d, ports):
        text = pw.config_text(arm, d, ports)
        assert 'listen = "127.0.0.1:8089"' in text, "config/sitl-udp.toml's [web] moved"
        return text.replace('listen = "127.0.0.1:8089"', 'listen = "127.0.0.1:%d"' % port)
    return config


def log(what):
    print("web_page: " + what, file=sys.stderr, flush=True)


def api(base, path):
    with urllib.request.urlopen(base + path, timeout=5) as r:
        return json.loads(r.read())


def wait(what, pred, timeout_s):
    end = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < end:
        try:
            last = pred()
            if last:
                return last
        except Exception as e:  # noqa: BLE001 (the page or the API not there yet)
            last = e
        time.sleep(0.05)
    raise TimeoutError("%s: not within %s s (last: %r)" % (what, timeout_s, last))


def browser(user_dir):
    opts = webdriver.ChromeOptions()
    for f in CHROMIUM_FLAGS + ["--user-data-dir=" + user_dir]:
        opts.add_argument(f)
    opts.binary_location = shutil.which("chromium") or "/usr/bin/chromium"
    driver = shutil.which("chromedriver") or "/usr/bin/chromedriver"
    return webdriver.Chrome(service=Service(executable_path=driver), options=opts)


class Run:
    def __init__(self, rig, page, base, out):
        self.rig, self.page, self.base, self.out = rig, page, base, out
        self.checks = []
        self.shots = []

    def text(self, id_):
        return self.page.find_element(By.ID, id_).text

    def shot(self, name):
        path = os.path.join(self.out, name)
        self.page.save_screenshot(path)
        self.shots.append(path)

    def check(self, name, fn):
        log("check " + name)
        t0 = time.monotonic()
        try:
            detail = fn()
            self.checks.append({"check": name, "ok": True, "detail": detail,
                                "s": round(time.monotonic() - t0, 2)})
        except Exception as e:  # noqa: BLE001 (a failed check is reported, the rest go on)
            self.checks.append({"check": name, "ok": False, "detail": str(e)})

    def click(self, id_):
        self.page.find_element(By.ID, id_).click()

    def api_state(self):
        return api(self.base, "api/state")["state"]

    # the checks

    def load(self):
        self.page.get(self.base)
        wait("the page says STANDBY", lambda: self.text("state") == "STANDBY", 30)
        wait("the joints table", lambda: len(self.page.find_elements(
            By.CSS_SELECTOR, "#joints tbody tr")) >= 6, 10)
        time.sleep(1.0)  # a second of plots
        self.shot("01-loaded.png")
        return {"state": self.text("state"), "law": self.text("law"), "bus": self.text("bus")}

    def refused(self):
        self.click("btn-stow")
        answer = wait("the refusal on the page", lambda: (
            lambda a: a if "refused" in a else None)(self.text("answer")), 5)
        assert "enable it first" in answer, answer
        self.shot("02-refused.png")
        return answer

    def enable(self):
        self.click("btn-enable")
        wait("the page says HOLD", lambda: self.text("state") == "HOLD", 10)
        assert self.api_state() == "HOLD"
        self.shot("03-enabled.png")
        return self.text("answer")

    def stow(self):
        q0 = self.rig.latest()["q_rad"]
        self.click("btn-stow")
        wait("the page says ACTIVE", lambda: self.text("state") == "ACTIVE", 10)
        assert self.api_state() == "ACTIVE", self.api_state()
        moved = wait("the true joints move", lambda: (lambda q: q if max(
            abs(a - b) for a, b in zip(q, q0)) > 0.1 else None)(self.rig.latest()["q_rad"]), 15)
        # the page's joints against the truth once the arm is still again (while it moves, the
        # browser's and WebDriver's latency on a loaded machine is what would be measured);
        # the angles of a continuous joint modulo a turn
        wait("the stow done (HOLD on the page)", lambda: self.text("state") == "HOLD", 40)
        wait("the true joints still", lambda: max(
            abs(v) for v in self.rig.latest()["qd_rad_s"]) < 0.02, 10)
        time.sleep(0.5)
        worst = 0.0
        for _ in range(5):
            truth = self.rig.latest()["q_rad"]
            shown = [float(c.text) for c in self.page.find_elements(
                By.CSS_SELECTOR, "#joints tbody tr td:nth-child(2)")][:len(truth)]
            for a, b in zip(shown, truth):
                d = math.remainder(a - b, 2 * math.pi)
                worst = max(worst, abs(d))
            time.sleep(0.2)
        self.shot("04-stowed.png")
        assert worst < 0.05, "the page's joints %.3f rad from the truth" % worst
        return {"moved_rad": round(max(abs(a - b) for a, b in zip(moved, q0)), 3),
                "page_vs_truth_rad": round(worst, 4)}

    def stop(self):
        # the arm moving back to where it started (G kept), then the stop in the move
        box = self.page.find_element(By.ID, "joints-target")
        box.clear()
        box.send_keys(",2.4,1.0,0,2.6,0")
        self.click("btn-joints")
        wait("the true joints moving", lambda: max(
            abs(v) for v in self.rig.latest()["qd_rad_s"]) > 0.05, 15)
        t_click = time.monotonic()
        self.click("btn-stop")
        wait("the page says FAULT", lambda: self.text("state") == "FAULT", 5)
        assert "ESTOP" in self.text("faults"), self.text("faults")
        assert self.api_state() == "FAULT"
        still = wait("the true joints still", lambda: max(
            abs(v) for v in self.rig.latest()["qd_rad_s"]) < 0.05, 1.5)
        t_still = time.monotonic() - t_click
        q1 = self.rig.latest()["q_rad"]
        time.sleep(1.0)
        q2 = self.rig.latest()["q_rad"]
        drift = max(abs(a - b) for a, b in zip(q1, q2))
        self.shot("05-stopped.png")
        assert drift < 0.02, "the arm moved %.3f rad after the stop" % drift
        return {"still_after_s": round(t_still, 2), "drift_1s_rad": round(drift, 4),
                "still": bool(still)}

    def view3d(self):
        canvases = self.page.find_elements(By.CSS_SELECTOR, "#view3d canvas")
        note = self.text("view3d-note")
        assert canvases or note, "neither a 3D view nor a reason"
        return {"canvas": bool(canvases), "note": note}

    def ws_rate(self):
        """States received by the page over 3 s, a second."""
        self.page.execute_script(
            "window.__n = 0; const u = new URL('ws', location.href); u.protocol = 'ws:';"
            "window.__ws = new WebSocket(u); window.__ws.onmessage = () => window.__n++;")
        time.sleep(0.5)
        n0 = self.page.execute_script("return window.__n")
        time.sleep(3.0)
        n1 = self.page.execute_script("return window.__n")
        self.page.execute_script("window.__ws.close()")
        return (n1 - n0) / 3.0


def page_bytes(base):
    total = 0
    for path in ["", "style.css", "vendor/uPlot.min.css", "vendor/uPlot.iife.min.js", "app.js",
                 "view3d.js", "plots.js", "vendor/three.module.min.js"]:
        with urllib.request.urlopen(base + path, timeout=5) as r:
            total += len(r.read())
    return total


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin-dir", required=True)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    port = pw.free_port()
    base = "http://127.0.0.1:%d/" % port
    try:
        rig = pw.Rig("bravo7", 1, a.bin_dir, config=web_config(port))
    except Exception as e:  # noqa: BLE001
        print(json.dumps({"ok": False, "error": "rig: %s" % e}))
        return 2
    user_dir = tempfile.mkdtemp(prefix="mavarm-web-chromium-")
    page = None
    try:
        log("rig in " + rig.dir)
        wait("the API says STANDBY", lambda: api(base, "api/state")["state"] == "STANDBY", 60)
        log("STANDBY; the browser")
        page = browser(user_dir)
        r = Run(rig, page, base, a.out)
        for name in ["load", "view3d", "refused", "enable", "stow", "stop"]:
            r.check(name, getattr(r, name))
        summary = {"ok": all(c["ok"] for c in r.checks), "checks": r.checks,
                   "screenshots": r.shots, "ws_states_per_s": round(r.ws_rate(), 1),
                   "page_bytes": page_bytes(base),
                   "browser": page.capabilities.get("browserVersion")}
    except Exception as e:  # noqa: BLE001
        summary = {"ok": False, "error": str(e), "logs": rig.log_tail()}
    finally:
        if page is not None:
            page.quit()
        shutil.rmtree(user_dir, ignore_errors=True)
        rig.stop()
    print(json.dumps(summary))
    return 0 if summary["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
