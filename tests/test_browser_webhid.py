"""The page's WebHID path in headless Chromium with a stubbed `navigator.hid`: the fake remote answers
the server's handshake and streams the project's recorded 0x31 reports, the page relays them,
and the server decodes them to exactly what the Python decoder gives for the same bytes."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from browser_support import ROOT, ServerThread, join_as, launch_chromium, require_browser

require_browser()
minari = pytest.importorskip("minari")
pytest.importorskip("aiohttp")

from playwright.sync_api import sync_playwright  # noqa: E402

from agents.record import recording_metadata  # noqa: E402
from agents.teleop import protocol as P  # noqa: E402
from agents.teleop.session import read_session  # noqa: E402
from agents.teleop.web.devices import WebHidBackend  # noqa: E402
from agents.teleop.web.server import TeleopServer  # noqa: E402

FIXTURE = os.path.join(ROOT, "tests", "data", "wiimote_gather_session.txt")

# A fake Wii Remote behind navigator.hid: it records what the page sends it, answers the
# calibration read (0x17) with the recorded 0x21 reply and, once the mode (0x12) is set and
# the first frame is drawn, emits the recorded input reports at 300 a second (3x as fast as
# they were recorded).
FAKE_HID = """
(() => {
  const reply = %(reply)s;
  const reports = %(reports)s;
  const sent = [];
  class FakeRemote extends EventTarget {
    constructor() { super(); this.opened = false; this.vendorId = 0x057e; this.productId = 0x0306;
                    this.productName = "Nintendo RVL-CNT-01"; this.streaming = false; }
    async open() { this.opened = true; }
    async close() { this.opened = false; }
    async sendReport(reportId, data) {
      sent.push([reportId, ...new Uint8Array(data.buffer || data, data.byteOffset || 0, data.byteLength)]);
      if (reportId === 0x17) setTimeout(() => this.emit(reply), 5);
      if (reportId === 0x12 && !this.streaming) { this.streaming = true; this.stream(); }
    }
    emit(bytes) {
      const event = new Event("inputreport");
      event.device = this;
      event.reportId = bytes[0];
      event.data = new DataView(new Uint8Array(bytes.slice(1)).buffer);
      this.dispatchEvent(event);
    }
    stream() {
      let i = 0;
      let start = null;
      const timer = setInterval(() => {
        if (window.teleop.stats.frames === 0) return;  // the server is not stepping yet
        if (start === null) start = performance.now();
        const due = Math.min(reports.length, Math.floor((performance.now() - start) * 0.3));  // 300 a second
        while (i < due) this.emit(reports[i++]);
        if (i >= reports.length) { clearInterval(timer); window.fakeHid.done = true; }
      }, 10);
    }
  }
  const remote = new FakeRemote();
  const hid = new EventTarget();
  hid.requestDevice = async (options) => { window.fakeHid.filters = options.filters; return [remote]; };
  hid.getDevices = async () => [remote];
  Object.defineProperty(Navigator.prototype, "hid", { get: () => hid, configurable: true });
  window.fakeHid = { sent, filters: null, done: false };
})();
"""


def recorded_reports():
    """The fixture's input reports: the calibration reply, and everything after it."""
    _, records = read_session(FIXTURE)
    reports = [list(r.payload[0]) for r in records if r.kind == "in"]
    assert reports[0][0] == P.IN_READ_DATA and any(r[0] == P.IN_STATUS for r in reports)
    return reports[0], reports[1:]


def test_webhid_reports_from_the_page_decode_as_in_python(datasets, monkeypatch):
    reply, reports = recorded_reports()
    decoded = []  # every Sample the server's WiimotePolicy got
    original_poll = WebHidBackend.poll

    def recording_poll(self):
        samples = original_poll(self)
        decoded.extend(samples)
        return samples

    monkeypatch.setattr(WebHidBackend, "poll", recording_poll)
    log = []
    server = TeleopServer(task_id="granular_env/Gather-v1", record_prefix="test/gather/webhid", episodes=5,
                          countdown=0.0, log=log.append)
    with ServerThread(server) as running, sync_playwright() as playwright:
        browser = launch_chromium(playwright)
        page = browser.new_page()
        page.add_init_script(FAKE_HID % {"reply": json.dumps(reply), "reports": json.dumps(reports)})
        join_as(page, running.url, "remote player", button="#play-webhid")
        relayed = len(reports) + 1  # the calibration reply too
        page.wait_for_function(f"window.fakeHid.done && window.teleop.stats.hidReports >= {relayed}", timeout=30000)
        accel_reports = sum(r[0] == P.IN_BUTTONS_ACCEL for r in reports)
        page.wait_for_function(f"window.teleop.state !== null && window.teleop.state.input_seq >= {relayed}",
                               timeout=30000)
        sent = page.evaluate("window.fakeHid.sent")
        filters = page.evaluate("window.fakeHid.filters")
        page.close()
        player = server.players[0]
        assert player.finished.wait(60)
        browser.close()
    assert player.error is None and not [line for line in log if "failed" in line], log

    # The page asked for Wii Remotes only, and passed the server's handshake to the remote.
    assert filters == [{"vendorId": 0x057E, "productId": 0x0306}, {"vendorId": 0x057E, "productId": 0x0330}]
    sent = [bytes(r) for r in sent]
    assert sent[:2] == [P.leds_report(P.player_leds(1)), P.read_memory_report(P.CALIBRATION_ADDRESS, 10)]
    assert sent[2:4] == [P.mode_report(), P.status_request()]
    assert sent.count(P.mode_report()) >= 2  # the mode again after the recorded status report

    # The Python decoder on the same bytes, in the same order.
    reference = P.HidSession()
    expected = []
    for report in [reply] + reports:
        expected += reference.feed(bytes(report), 0.0)
    assert reference.calibration.zero == (521, 521, 521)
    got = [s.accel for s in decoded if s.accel is not None]
    want = [s.accel for s in expected if s.accel is not None]
    assert len(got) == len(want) == accel_reports
    np.testing.assert_array_equal(np.array(got), np.array(want))
    assert [s.buttons for s in decoded] == [s.buttons for s in expected]

    dataset = minari.load_dataset("test/gather/webhid-remote_player-v0")
    meta = recording_metadata(dataset)
    assert meta["device"] == "webhid" and meta["device_info"]["product"] == "Nintendo RVL-CNT-01"
    assert meta["device_info"]["calibration"]["zero"] == [521, 521, 521]
    episodes = list(dataset.iterate_episodes())
    assert len(episodes) >= 3 and all(e.truncations[-1] for e in episodes)  # Home ended the first ones
    assert np.abs(np.concatenate([e.actions[:, :2] for e in episodes])).max() > 0.05
