"""The test-control side channel: JSON lines over TCP, for tests that run the simulator as a
separate process (``critter-sim run --control-port PORT``).

One request per line, one reply per line. Replies are ``{"ok": true, ...}`` or
``{"ok": false, "error": "..."}``. Requests that change the simulator are applied between two
ticks. Operations:

  {"op": "state"}                                   true state (pose, speeds, motors) and tick
  {"op": "reading"}                                 the 46 raw readings of the current tick
  {"op": "stats"}                                   the runner's statistics
  {"op": "set_pose", "x": 1.3, "y": 0.45, "heading_deg": 90}   any of the three
  {"op": "pause"} / {"op": "resume"}
  {"op": "pause_at", "tick": 2000}                  park once the world reaches that tick
  {"op": "silence_motor", "motor": 1, "silent": true}
  {"op": "stick_sensor", "sensor": "MagX", "value": 123}       value optional
  {"op": "unstick_sensor", "sensor": "MagX"}
  {"op": "frame_faults", "loss_rate": 0.1, "corrupt_rate": 0.0}
  {"op": "stop"}                                    end the run (the CLI then exits 0)
"""

from __future__ import annotations

import json
import math
import socketserver
import threading
from dataclasses import asdict
from typing import Any

from critter_sim.robot_bus import BusRunner


class ControlError(ValueError):
    """A control request is malformed; the message says what is expected."""


class ControlServer:
    def __init__(self, runner: BusRunner, host: str = "127.0.0.1", port: int = 0) -> None:
        self.runner = runner
        server = self

        class Handler(socketserver.StreamRequestHandler):
            def handle(self) -> None:
                try:
                    while line := self.rfile.readline(MAX_LINE + 1):
                        if len(line) > MAX_LINE:
                            # No end in sight: refuse, and hang up rather than read on.
                            self._reply({"ok": False, "error": f"a request line is at most "
                                         f"{MAX_LINE} bytes"})  # fmt: skip
                            return
                        if line.strip():
                            self._reply(server.handle_line(line))
                except OSError:
                    return  # the client went away (before its reply, say): nothing to answer

            def _reply(self, reply: dict[str, Any]) -> None:
                self.wfile.write((json.dumps(reply) + "\n").encode())
                self.wfile.flush()

        socketserver.ThreadingTCPServer.allow_reuse_address = True
        self._server = socketserver.ThreadingTCPServer((host, port), Handler)
        self._server.daemon_threads = True
        self.port = self._server.server_address[1]
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)

    def start(self) -> ControlServer:
        self._thread.start()
        return self

    def close(self) -> None:
        self._server.shutdown()
        self._server.server_close()

    def handle_line(self, line: bytes) -> dict[str, Any]:
        try:
            try:
                request = json.loads(line, parse_int=_parse_int)
            except UnicodeDecodeError:
                raise ControlError("not JSON: a request is UTF-8 text") from None
            if not isinstance(request, dict) or not isinstance(request.get("op"), str):
                raise ControlError('a request is a JSON object with a string "op"')
            return {"ok": True, **self.handle(request)}
        except json.JSONDecodeError as e:
            return {"ok": False, "error": f"not JSON: {e}"}
        except RecursionError:
            return {"ok": False, "error": "not JSON: nested too deep"}
        except (ControlError, ValueError, KeyError, TypeError, OverflowError) as e:
            return {"ok": False, "error": str(e)}

    def _mutate(self, fn) -> None:
        # Between two ticks; a parked world stays parked.
        with self.runner.paused() as sim:
            fn(sim)

    def handle(self, req: dict[str, Any]) -> dict[str, Any]:
        op = req["op"]
        runner, sim = self.runner, self.runner.sim
        if op == "state":
            st = sim.true_state()
            d = asdict(st)
            d["heading_deg"] = st.heading_deg
            return {"state": d, "parked": runner.parked}
        if op == "reading":
            return {"tick": sim.tick, "reading": sim.reading(), "parked": runner.parked}
        if op == "stats":
            return {"stats": runner.stats_now()}
        if op == "set_pose":
            args = {k: _number(req, k) for k in ("x", "y", "heading_deg") if k in req}
            self._mutate(lambda s: s.set_pose(**args))
            return {}
        if op == "pause":
            runner.pause()
            return {"tick": sim.tick}
        if op == "resume":
            runner.resume()
            return {}
        if op == "pause_at":
            tick = req.get("tick")
            if not isinstance(tick, int) or isinstance(tick, bool) or tick < 0:
                raise ControlError('"tick" must be a tick number (an integer, 0 or more)')
            runner.pause_at(tick)
            return {"tick": sim.tick}
        if op == "silence_motor":
            motor = req.get("motor")
            silent = req.get("silent", True)
            if isinstance(motor, bool) or not isinstance(motor, int) or motor not in (0, 1, 2):
                raise ControlError('"motor" must be 0, 1 or 2')
            if not isinstance(silent, bool):
                raise ControlError('"silent" must be true or false')
            self._mutate(lambda s: s.silence_motor(motor, silent))
            return {}
        if op in ("stick_sensor", "unstick_sensor") and (
            not isinstance(req.get("sensor"), str | int) or isinstance(req.get("sensor"), bool)
        ):
            raise ControlError('"sensor" must be a sensor name (e.g. "MagX") or index')
        if op == "stick_sensor":
            sensor, value = req.get("sensor"), req.get("value")
            if value is not None and (not isinstance(value, int) or isinstance(value, bool)):
                raise ControlError('"value" must be an integer')
            self._mutate(lambda s: s.stick_sensor(sensor, value))
            return {}
        if op == "unstick_sensor":
            self._mutate(lambda s: s.unstick_sensor(req.get("sensor")))
            return {}
        if op == "frame_faults":
            runner.set_frame_faults(_number(req, "loss_rate", 0.0),
                                    _number(req, "corrupt_rate", 0.0))  # fmt: skip
            return {}
        if op == "stop":
            runner.stop()
            return {}
        raise ControlError(
            f"unknown op {op!r}; ops: state, reading, stats, set_pose, pause, resume, pause_at, "
            "silence_motor, stick_sensor, unstick_sensor, frame_faults, stop"
        )


# The longest request line taken (a request is a few dozen bytes).
MAX_LINE = 1 << 20


def _parse_int(digits: str) -> int:
    # Python refuses integers of more than 4,300 digits with a hint for its own programmers;
    # no request needs more than a few.
    if len(digits) > 30:
        raise ControlError(f"a number of {len(digits)} digits: no request takes one that long")
    return int(digits)


def _number(req: dict[str, Any], key: str, default: float | None = None) -> float:
    value = req.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ControlError(f'"{key}" must be a number, got {value!r}')
    # JSON from Python's encoder may carry NaN and Infinity; no request means either (nor an
    # integer too large for a float).
    if (isinstance(value, int) and abs(value) > 1e300) or not math.isfinite(value):
        raise ControlError(f'"{key}" must be a finite number, got {value!r}')
    return float(value)
