"""The Delta address map and the mailbox layout: addresses, seams, word order, non-overlap."""

import pytest

from hil.plc.registers import (
    BANKS,
    COMMAND_FIELDS,
    FIELDS,
    MAX_READ_WORDS,
    STATUS_FIELDS,
    STATUS_FIRST,
    STATUS_WORDS,
    Operand,
    d_address,
    int32_to_words,
    locate,
    split_requests,
    words_to_int32,
    writable_ranges,
)


@pytest.mark.parametrize(
    ("operand", "address"),
    [("D0", 0x1000), ("D100", 0x1064), ("D4095", 0x1FFF), ("D4096", 0x9000), ("D11999", 0x9000 + 7903),
     ("M0", 0x0800), ("M1535", 0x0DFF), ("M1536", 0xB000), ("X0", 0x0400), ("X17", 0x040F),
     ("Y10", 0x0508), ("Y7", 0x0507)],
)
def test_operands_map_to_the_documented_modbus_addresses(operand, address):
    assert Operand.parse(operand).address == address


def test_x_and_y_numbers_are_octal():
    assert Operand.parse("Y10").number == 8
    assert str(Operand("X", 15)) == "X17"
    with pytest.raises(ValueError):
        Operand.parse("X8")


def test_locate_inverts_the_address_of_every_served_device():
    for operand in ("D0", "D4095", "D4096", "D9979", "M0", "M1535", "M1536", "M4095", "X17", "Y10"):
        parsed = Operand.parse(operand)
        assert locate(parsed.address, bits=parsed.device != "D") == (parsed.device, parsed.number)


def test_requests_are_split_at_the_d4095_seam_and_the_size_limit():
    pieces = split_requests("D", 4000, 300, 123)
    assert pieces == [(4000, 96), (4096, 123), (4219, 81)]
    assert sum(n for _, n in pieces) == 300


def test_32_bit_values_keep_the_low_word_first():
    assert list(int32_to_words([0x12345678, -2])) == [0x5678, 0x1234, 0xFFFE, 0xFFFF]
    assert list(words_to_int32([0x5678, 0x1234, 0xFFFE, 0xFFFF])) == [0x12345678, -2]


def test_mailbox_fields_do_not_overlap():
    used = [d for field in STATUS_FIELDS + COMMAND_FIELDS for d in range(field.d, field.last + 1)]
    assert len(used) == len(set(used))


def test_status_block_is_one_contiguous_read():
    assert STATUS_WORDS <= MAX_READ_WORDS
    spans = sorted((f.d, f.last) for f in STATUS_FIELDS)
    assert all(a_last + 1 == b_first for (_, a_last), (b_first, _) in zip(spans, spans[1:]))
    assert spans[0][0] == STATUS_FIRST


def test_command_sequence_number_is_the_last_command_word():
    assert FIELDS["cmd_seq"].d == max(f.last for f in COMMAND_FIELDS)


def test_banks_sit_in_one_d_area_clear_of_each_other_and_the_mailbox():
    for bank in BANKS:
        assert d_address(bank.d) >= 0x9000 and bank.last <= 11999
    assert BANKS[0].last < BANKS[1].d
    status = set(range(STATUS_FIRST, STATUS_FIRST + STATUS_WORDS))
    for first, last in writable_ranges():
        assert not status & set(range(first, last + 1))
