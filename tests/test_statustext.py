"""STATUSTEXT chunking (MAVLink 2 id/chunk_seq) and its reassembly."""

from __future__ import annotations

import pytest

from touchdownd.vehicle import mavlink as mv


def test_a_short_text_is_one_message_with_id_0():
    (f,) = mv.statustexts("touchdownd: ready", 6, 5)
    assert f == {"severity": 6, "text": "touchdownd: ready", "id": 0, "chunk_seq": 0}


@pytest.mark.parametrize("n", [51, 99, 100, 150, 237])
def test_long_texts_go_as_chunks_of_one_id_and_come_back_whole(n):
    text = "".join(chr(ord("a") + k % 26) for k in range(n))
    fields = mv.statustexts(text, 4, 42)
    assert {f["id"] for f in fields} == {42} and [f["chunk_seq"] for f in fields] == list(range(len(fields)))
    assert all(len(f["text"]) == 50 for f in fields[:-1]) and len(fields[-1]["text"]) < 50  # the end is marked
    whole = mv.StatusTextAssembler()
    out = [whole.add((1, 191), f["text"], f["id"]) for f in fields]
    assert out[:-1] == [None] * (len(fields) - 1) and out[-1] == text


def test_chunks_of_two_senders_do_not_mix():
    whole = mv.StatusTextAssembler()
    a, b = mv.statustexts("A" * 60, 6, 1), mv.statustexts("B" * 60, 6, 1)
    assert whole.add("x", a[0]["text"], 1) is None and whole.add("y", b[0]["text"], 1) is None
    assert whole.add("x", a[1]["text"], 1) == "A" * 60 and whole.add("y", b[1]["text"], 1) == "B" * 60
