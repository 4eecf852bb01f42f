"""Teleoperation from a web page: a phone's tilt or a Wii Remote over WebHID as the pan handle.

  devices.py    the page's inputs as WiimotePolicy backends: PhoneBackend (orientation,
                motion, on-screen buttons) and WebHidBackend (raw reports relayed by the page)
  player.py     PlayerSession: one env per connected page, paced at the control rate, in a thread
  recording.py  the one place that records a player's episodes (agents/record.py) and names datasets
  server.py     the aiohttp app: the page, its assets and the websocket; start and graceful stop
  tls.py        the self-signed certificate phones need for sensors (HTTPS), the LAN address
  cli.py        `serve-teleop` / scripts/serve_teleop.py: arguments, the address and its QR code
  static/       the page (HTML, JS, CSS)
"""
