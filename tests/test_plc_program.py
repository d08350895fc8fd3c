"""The IL program and the Python register map name the same devices and the same constants."""

import re
from pathlib import Path

import pytest

import hil.plc
from hil.config import BackendConfig
from hil.plc.registers import (
    BANK_SEGMENTS,
    BANKS,
    COMMAND_FIELDS,
    IO_PINS,
    MAILBOX_VERSION,
    MAX_HEARTBEAT_TIMEOUT_MS,
    MAX_PULSE_HZ,
    MAX_SEGMENT_MS,
    PROGRAM_DEVICES,
    PULSE_CHANNELS,
    SEGMENT_WORDS,
    SPECIAL_DEVICES,
    STATUS_FIELDS,
    STOP_RAMP_SEGMENTS,
    Command,
    Operand,
)

PROGRAM = Path(hil.plc.__file__).parent / "program" / "scara_mailbox.il"
_PLAIN = re.compile(r"^([DMXY][0-9]+)(?:[EF][0-7])?$")
_NIBBLES = re.compile(r"^K([1-8])([MXY][0-9]+)$")


def instructions() -> list[list[str]]:
    lines = PROGRAM.read_text(encoding="utf-8").splitlines()
    return [line.split() for line in lines if line.strip() and not line.lstrip().startswith(";")]


def used_operands() -> set[tuple[str, int]]:
    """Every D/M/X/Y element the program names, with KnM220-style bit groups expanded."""
    used = set()
    for tokens in instructions():
        for token in tokens[1:]:
            if match := _NIBBLES.match(token):
                first = Operand.parse(match.group(2))
                used |= {(first.device, first.number + i) for i in range(4 * int(match.group(1)))}
            elif match := _PLAIN.match(token):
                operand = Operand.parse(match.group(1))
                used.add((operand.device, operand.number))
    return used


def mapped_operands() -> dict[tuple[str, int], str]:
    """Every element the Python map names, with the entry naming it."""
    mapped = {}
    for field in STATUS_FIELDS + COMMAND_FIELDS:
        mapped.update({("D", d): field.name for d in range(field.d, field.last + 1)})
    for bank in BANKS:
        mapped.update({("D", d): f"bank {bank.index}" for d in range(bank.d, bank.last + 1)})
    pins = [*IO_PINS, *PROGRAM_DEVICES, *SPECIAL_DEVICES, *(pin for pair in PULSE_CHANNELS for pin in pair)]
    for pin in pins:
        mapped.update({(o.device, o.number): pin.name for o in pin.operands()})
    return mapped


def test_every_device_the_program_uses_is_in_the_register_map():
    unknown = sorted(used_operands() - set(mapped_operands()))
    assert not unknown, f"devices missing from hil/plc/registers.py: {unknown}"


def test_every_mailbox_word_is_handled_by_the_program():
    used = used_operands()
    missing = [
        f.name for f in STATUS_FIELDS + COMMAND_FIELDS if not any(("D", d) in used for d in range(f.d, f.last + 1))
    ]
    assert not missing


@pytest.mark.parametrize(
    "pins", [IO_PINS, PROGRAM_DEVICES, SPECIAL_DEVICES, [p for pair in PULSE_CHANNELS for p in pair]]
)
def test_every_listed_device_appears_in_the_program(pins):
    timers = {(t[0], int(t[1:])) for tokens in instructions() for t in tokens if re.fullmatch(r"T[0-9]+", t)}
    used = used_operands() | timers
    stale = [pin.name for pin in pins if not any((o.device, o.number) in used for o in pin.operands())]
    assert not stale


def test_pulse_outputs_drive_channels_in_joint_order():
    drives = [tokens[3:5] for tokens in instructions() if tokens[0] == "DDRVI"]
    assert drives == [[pulse.operand, direction.operand] for pulse, direction in PULSE_CHANNELS]


def test_program_constants_agree_with_the_map():
    text = " ".join(" ".join(tokens) for tokens in instructions())
    assert f"MOV K{MAILBOX_VERSION} D100" in text
    assert f"K{MAX_PULSE_HZ}" in text and f"K{STOP_RAMP_SEGMENTS} D314" in text
    assert f"OR> D135 K{BANK_SEGMENTS}" in text and f"OR> D132 K{MAX_SEGMENT_MS}" in text
    assert f"MUL D134 K{BANKS[1].d - BANKS[0].d} D320 ADD D320 K{BANKS[0].d} D332" in text
    assert f"MUL D107 K{SEGMENT_WORDS} D320" in text



def test_scenario_limits_keep_the_program_timers_in_16_bits():
    fields = BackendConfig.model_fields
    assert _upper(fields["segment_ms"]) == MAX_SEGMENT_MS and MAX_SEGMENT_MS * BANK_SEGMENTS < 32768
    assert _upper(fields["heartbeat_timeout_ms"]) == MAX_HEARTBEAT_TIMEOUT_MS < 32768


def _upper(field) -> float:
    return next(meta.le for meta in field.metadata if getattr(meta, "le", None) is not None)


def test_command_dispatch_covers_every_command_code():
    text = " ".join(" ".join(tokens) for tokens in instructions())
    assert all(f"LD= D133 K{int(code)} CALL" in text for code in Command)


def test_every_jump_and_call_target_is_defined_once():
    tokens = instructions()
    labels = [t[0] for t in tokens if len(t) == 1 and re.fullmatch(r"P[0-9]+", t[0])]
    targets = {t[1] for t in tokens if t[0] in ("CJ", "CALL")}
    assert len(labels) == len(set(labels)) and targets <= set(labels)
