"""Decoding Skybrush light programs (bytecode) into colour tracks.

Layout as documented for the Skybrush / ledctrl LED controller: one opcode
byte, fixed byte arguments, the last argument of timed commands a varint
(unsigned LEB128: 7 bits per byte, high bit = more). Durations and timestamps
are in ticks of 1/50 s (``TICK_S``). Decoded: END, NOP, SLEEP, WAIT_UNTIL,
SET_COLOR/GRAY/BLACK/WHITE, FADE_TO_COLOR/GRAY/BLACK/WHITE, LOOP_BEGIN/END
(a count of 0 loops until the show ends). Skipped, with a note: RESET_CLOCK,
SET/FADE_FROM_CHANNELS (colours come from RC channels at run time), JUMP and
TRIGGERED_JUMP (control flow the importer cannot follow statically).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from shared.errors import ShowError

__all__ = ["TICK_S", "LightTrack", "decode_light_program"]

TICK_S = 0.02
_MAX_POINTS = 200_000
_MAX_STEPS = 2_000_000

# opcode: (name, fixed byte args, has trailing varint)
_OPS: dict[int, tuple[str, int, bool]] = {
    0x00: ("END", 0, False),
    0x01: ("NOP", 0, False),
    0x02: ("SLEEP", 0, True),
    0x03: ("WAIT_UNTIL", 0, True),
    0x04: ("SET_COLOR", 3, True),
    0x05: ("SET_GRAY", 1, True),
    0x06: ("SET_BLACK", 0, True),
    0x07: ("SET_WHITE", 0, True),
    0x08: ("FADE_TO_COLOR", 3, True),
    0x09: ("FADE_TO_GRAY", 1, True),
    0x0A: ("FADE_TO_BLACK", 0, True),
    0x0B: ("FADE_TO_WHITE", 0, True),
    0x0C: ("LOOP_BEGIN", 1, False),
    0x0D: ("LOOP_END", 0, False),
    0x0E: ("RESET_CLOCK", 0, False),
    0x10: ("SET_COLOR_FROM_CHANNELS", 3, True),
    0x11: ("FADE_TO_COLOR_FROM_CHANNELS", 3, True),
    0x12: ("JUMP", 0, True),
    0x13: ("TRIGGERED_JUMP", 1, True),
}


@dataclass
class LightTrack:
    """Piecewise-linear colour over time: points (t s, (r, g, b)); a step is two points."""

    points: list[tuple[float, tuple[int, int, int]]] = field(default_factory=list)
    skipped: dict[str, int] = field(default_factory=dict)


class _Reader:
    def __init__(self, code: bytes, where: str) -> None:
        self.code, self.pc, self.where = code, 0, where

    def byte(self) -> int:
        if self.pc >= len(self.code):
            raise ShowError("light program ends inside an instruction", where=self.where)
        b = self.code[self.pc]
        self.pc += 1
        return b

    def varint(self) -> int:
        out, shift = 0, 0
        while True:
            b = self.byte()
            out |= (b & 0x7F) << shift
            if not b & 0x80:
                return out
            shift += 7
            if shift > 35:
                raise ShowError("light program varint too long", where=f"{self.where}@{self.pc}")


def decode_light_program(code: bytes, end_time: float, where: str) -> LightTrack:
    """Run the program symbolically from t = 0 until END or ``end_time`` (s)."""
    rd = _Reader(code, where)
    tr = LightTrack()
    t = 0.0
    cur = (0, 0, 0)
    tr.points.append((0.0, cur))
    loops: list[tuple[int, int]] = []  # (start pc, remaining; -1 = forever)

    def hold(dur: float) -> None:
        nonlocal t
        t += dur

    def step(rgb: tuple[int, int, int]) -> None:
        nonlocal cur
        if rgb != cur:
            tr.points.append((t, cur))
            tr.points.append((t, rgb))
        cur = rgb

    def fade(rgb: tuple[int, int, int], dur: float) -> None:
        nonlocal cur, t
        tr.points.append((t, cur))
        t += dur
        tr.points.append((t, rgb))
        cur = rgb

    steps = 0
    while rd.pc < len(code) and t <= end_time and len(tr.points) < _MAX_POINTS:
        steps += 1
        if steps > _MAX_STEPS:
            tr.skipped["loop without time advance"] = 1
            break
        op = rd.byte()
        if op not in _OPS:
            raise ShowError(
                f"unknown light opcode 0x{op:02X}",
                where=f"{where}@{rd.pc - 1}",
                why="not in the documented instruction set",
            )
        name, nfix, var = _OPS[op]
        args = [rd.byte() for _ in range(nfix)]
        dur = rd.varint() * TICK_S if var else 0.0
        if name == "END":
            break
        if name in {"NOP"}:
            continue
        if name == "SLEEP":
            hold(dur)
        elif name == "WAIT_UNTIL":
            t = max(t, dur)
        elif name in {"SET_COLOR", "SET_GRAY", "SET_BLACK", "SET_WHITE"}:
            rgb = _rgb(name, args)
            step(rgb)
            hold(dur)
        elif name.startswith("FADE_TO_") and "CHANNELS" not in name:
            fade(_rgb(name, args), dur)
        elif name == "LOOP_BEGIN":
            loops.append((rd.pc, args[0] - 1 if args[0] else -1))
        elif name == "LOOP_END":
            if loops:
                start, left = loops[-1]
                if left != 0:
                    loops[-1] = (start, left - 1 if left > 0 else -1)
                    rd.pc = start
                else:
                    loops.pop()
        else:
            tr.skipped[name] = tr.skipped.get(name, 0) + 1
            if name == "JUMP":
                break  # the program's remainder depends on where it jumps
            hold(dur if "CHANNELS" in name else 0.0)
    tr.points.append((max(t, tr.points[-1][0]), cur))
    return tr


def _rgb(name: str, args: list[int]) -> tuple[int, int, int]:
    if name.endswith("COLOR"):
        return (args[0], args[1], args[2])
    if name.endswith("GRAY"):
        return (args[0], args[0], args[0])
    if name.endswith("BLACK"):
        return (0, 0, 0)
    return (255, 255, 255)
