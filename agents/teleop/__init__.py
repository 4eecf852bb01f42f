"""Human policies: a Wii Remote (evdev or raw HID backends, or a recorded replay) or the keyboard.

  protocol.py  the remote's HID reports, calibration and the hid-wiimote event codes (pure)
  wiimote.py   WiimotePolicy: orientation, filter, dead zone, gain, flick, buttons
  backends.py  EvdevBackend (kernel driver), HidrawBackend (hidapi), open errors with fixes
  session.py   the recorded-session text format, SessionRecorder, ReplayBackend
  keyboard.py  KeyboardPolicy (arrows/WASD, Space; pygame joystick)
  control.py   target pose -> tilt-rate action, shared by all of them
  web/         the same policies from a browser: a phone's tilt or a WebHID remote (granular-serve-teleop)
"""
