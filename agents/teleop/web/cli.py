"""`granular-serve-teleop` (and scripts/serve_teleop.py): serve the browser teleop page until Ctrl-C.

    granular-serve-teleop --task gather --record granular/gather/web     (HTTPS on the LAN, port 8443)
    granular-serve-teleop --http --host 127.0.0.1 --port 8000             (this machine only)

Prints the address to open on a phone with a QR code of it. Each page that joins plays
--episodes episodes (reset with seed + i) recorded as the Minari dataset
<record>-<player>-v<n>. Ctrl-C, SIGTERM or SIGHUP (a closed terminal) ends every session like
a Ctrl-C in scripts/teleop.py: every finished episode is kept, the current one truncated, each
dataset written before the server exits (status 0; 129 after SIGHUP), and a page that joins
meanwhile is refused. Signals during the saves, and after them until the lines saying where the
datasets are, wait for them (teleop.py's StopSignals; three after the saves end the wait as the
signal would; none ends a save, so one that hangs ends only by a SIGKILL) and change no exit
status. Killed outright (SIGKILL, the OOM killer, a power loss), it keeps every finished episode
on disk: granular-recover saves them. A user error is one line on stderr, status 2.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import signal
import sys

from granular_env import ENV_IDS

PROG = "serve_teleop"
WILDCARD_HOSTS = ("0.0.0.0", "::", "")
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")


class UsageError(Exception):
    """One message on stderr and exit status 2."""


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n")[0])
    p.add_argument("--task", choices=sorted(ENV_IDS), default="gather")
    p.add_argument("--record", metavar="PREFIX", default=None,
                   help="dataset id prefix; each session is PREFIX-<player>-v<n> (default granular/<task>/web)")
    p.add_argument("--no-record", action="store_true", help="play without recording")
    p.add_argument("--episodes", type=int, default=5, help="episodes per player session")
    p.add_argument("--seed", type=int, default=0, help="episode i is reset with seed + i")
    p.add_argument("--countdown", type=float, default=3.0, help="seconds before each episode")
    p.add_argument("--host", default="0.0.0.0", help="address to listen on (default: every interface)")
    p.add_argument("--port", type=int, default=8443, help="port (0: any free one)")
    p.add_argument("--http", action="store_true",
                   help="plain HTTP: sensors and WebHID then work only on this machine (http://127.0.0.1)")
    p.add_argument("--cert", help="PEM certificate to serve instead of the self-signed one (with --key)")
    p.add_argument("--key", help="PEM private key of --cert")
    p.add_argument("--cert-dir", default=None, help="where the self-signed certificate is kept")
    p.add_argument("--max-players", type=int, default=8)
    p.add_argument("--no-qr", action="store_true", help="do not print the QR code")
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error(f"--episodes must be >= 1, got {args.episodes}")
    from agents.record import max_first_seed

    if not 0 <= args.seed <= max_first_seed(args.episodes):
        p.error(f"--seed must be in 0..{max_first_seed(args.episodes)} (episode i is reset with seed + i), "
                f"got {args.seed}")
    if not 0 <= args.countdown <= 60:
        p.error(f"--countdown must be 0 to 60 seconds, got {args.countdown}")
    if not 0 <= args.port <= 65535:
        p.error(f"--port must be in 0..65535, got {args.port}")
    if args.max_players < 1:
        p.error(f"--max-players must be >= 1, got {args.max_players}")
    if (args.cert is None) != (args.key is None):
        p.error("--cert and --key go together")
    if args.http and args.cert:
        p.error("--http serves plain HTTP: drop --cert/--key, or drop --http")
    if args.no_record and args.record:
        p.error("--no-record and --record exclude each other")
    return args


def terminal_qr(text: str) -> str:
    """A QR code of `text` drawn with block characters, or a hint when segno is missing."""
    try:
        import segno
    except ImportError:
        return "(pip install segno to see a QR code of the address here)"
    import io

    out = io.StringIO()
    segno.make(text, error="l").terminal(out=out, compact=True)
    return out.getvalue()


def announcement(url: str, host: str, lan: str | None, *, http: bool, qr: bool, prefix: str | None) -> list[str]:
    """What the terminal shows once the server listens: where to point a phone (and its QR code)."""
    scheme, port = url.split("://")[0], url.rsplit(":", 1)[1].rstrip("/")
    lines = [f"serving on {url}"]
    if http and host not in LOOPBACK_HOSTS:
        lines.append("note: over plain HTTP, phones give the page no sensors (it is not a secure context); "
                     "drop --http to serve HTTPS")
    if lan is not None:
        phone_url = f"{scheme}://{lan}:{port}/"
        lines.append(f"on your phone (same Wi-Fi), open {phone_url}"
                     + ("" if http else " and accept the self-signed certificate (README: Play from your phone)"))
        if qr:
            lines.append(terminal_qr(phone_url))
    elif host in WILDCARD_HOSTS:
        lines.append(f"no LAN address found: this machine's page is at {scheme}://127.0.0.1:{port}/")
    lines.append("recording to " + (f"{prefix}-<player>-v<n>" if prefix else "nothing (--no-record)")
                 + "; Ctrl-C stops and saves")
    return lines


def _ssl_context(args, hosts):
    from .tls import default_cert_dir, ensure_certificate, server_ssl_context

    if args.http:
        return None
    try:
        if args.cert:
            return server_ssl_context(args.cert, args.key)
        cert, key = ensure_certificate(args.cert_dir or default_cert_dir(), hosts)
        print(f"HTTPS certificate (self-signed): {cert}", flush=True)
        return server_ssl_context(cert, key)
    except (ImportError, ValueError, OSError) as err:
        raise UsageError(str(err)) from err


def say(line: str) -> None:
    """print(line), flushed; when stdout fails (a hung-up terminal: EIO) the line is dropped and
    stdout pointed at os.devnull, so that no log line stops the sessions' saves or the exit status."""
    from agents.record import leave_the_terminal

    try:
        print(line, flush=True)
    except OSError:
        leave_the_terminal((1,), ttys_only=False)


async def serve(args) -> int:
    """Serve until a stop signal, then save every session. The signals are agents.record.StopSignals',
    held as scripts/teleop.py holds them (args.signals, released by main once the lines saying where
    the datasets are, and the event loop's close, are done)."""
    from agents.record import StopSignals, stop_detail

    from .tls import lan_address

    server, prefix = _server(args)
    lan = lan_address() if args.host in WILDCARD_HOSTS else None
    context = _ssl_context(args, [h for h in (lan, args.host) if h and h not in WILDCARD_HOSTS])
    print(f"loading {ENV_IDS[args.task]}...", flush=True)
    try:  # a signal before it listens (the warm-up) ends the process as it would have: no session is there yet
        url = await server.start(args.host, args.port, context)
    except OSError as err:
        raise UsageError(f"cannot listen on {args.host}:{args.port}: {err.strerror or err}") from err
    stopping, loop = asyncio.Event(), asyncio.get_running_loop()
    # no await from the listening socket's start to here: no page can join before the signals are held
    args.signals = signals = StopSignals(hold_after_save=True, on_signal=lambda sig: _wake(loop, stopping, signals))
    with signals:  # SIGHUP too: a closed terminal's default action would lose every session
        for line in announcement(url, args.host, lan, http=args.http, qr=not args.no_qr, prefix=prefix):
            say(line)
        try:
            await stopping.wait()
        finally:  # each session's detail names the signal, as scripts/teleop.py's summary does
            await server.stop(detail=stop_detail(signals.received))
        signals.saved = True  # from now on, signals only count against the hold until main releases it
    saved = [(p.player, p.dataset_id, p.summary.episodes) for p in server.players
             if p.summary is not None and p.summary.episodes and p.dataset_id]
    for player, dataset_id, episodes in saved:
        say(f"saved {dataset_id}: {episodes} episode(s) by {player}")
    say(f"stopped; {len(saved)} dataset(s) saved")
    received = signals.received
    return 128 + signal.SIGHUP if received and received[0] == getattr(signal, "SIGHUP", None) else 0


def _server(args):
    """(the TeleopServer of `args`, its dataset prefix), after the note on what a killed recorder left."""
    from .server import TeleopServer

    prefix = None if args.no_record else (args.record or f"granular/{args.task}/web")
    try:
        server = TeleopServer(task_id=ENV_IDS[args.task], record_prefix=prefix, episodes=args.episodes,
                              seed=args.seed, countdown=args.countdown, max_players=args.max_players,
                              log=say)
    except ValueError as err:
        raise UsageError(f"--record: {err}" if prefix and "prefix" in str(err) else str(err)) from err
    except ImportError as err:
        raise UsageError(str(err)) from err
    if prefix is not None:
        from agents.recovery import unsaved_note

        note = unsaved_note(PROG)  # a recording of an earlier run that was killed
        if note is not None:
            say(note)
    return server, prefix


def _wake(loop, stopping: asyncio.Event, signals) -> None:
    """From the signal handler (agents.record.StopSignals' on_signal): tell the event loop to stop."""

    def stop() -> None:
        if stopping.is_set() and not signals.saved:
            say("still saving the players' datasets; they are written before the server exits (signals wait "
                "for them; a save that hangs ends only by a SIGKILL, which leaves its finished episodes to "
                "granular-recover)")
        stopping.set()

    with contextlib.suppress(RuntimeError):  # the loop has closed (the datasets are saved): the hold counts it
        loop.call_soon_threadsafe(stop)


def main(argv=None) -> int:
    args = parse_args(argv)
    args.signals = None  # agents.record.StopSignals: from listening until the lines saying where the datasets are
    try:
        return asyncio.run(serve(args))
    except UsageError as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 2
    finally:
        if args.signals is not None:
            args.signals.release()


if __name__ == "__main__":
    sys.exit(main())
