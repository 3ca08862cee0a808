"""Every frame type round-trips exactly through the codec; bad payloads raise CodecError."""

from __future__ import annotations

import dataclasses
import typing

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from mbotd import messages as m

DTYPES = [np.float32, np.float64, np.int8, np.int16, np.int64, np.uint8, np.uint16, np.bool_]

scalars = st.one_of(
    st.integers(-(2**63), 2**63 - 1), st.floats(allow_nan=True), st.text(max_size=8), st.booleans()
)


def arrays() -> st.SearchStrategy[np.ndarray]:
    return st.sampled_from(DTYPES).flatmap(
        lambda dt: hnp.arrays(dt, hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=5))
    )


def strategy_for(cls: type[m.Frame]) -> st.SearchStrategy[m.Frame]:
    hints = typing.get_type_hints(cls)
    parts = []
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        origin = typing.get_origin(tp)
        if tp is int:
            parts.append(st.integers(-(2**63), 2**63 - 1))
        elif tp is float:
            parts.append(st.floats(allow_nan=True, allow_infinity=True))
        elif tp is str:
            parts.append(st.text(max_size=20))
        elif tp is bool:
            parts.append(st.booleans())
        elif origin is dict:
            parts.append(st.dictionaries(st.text(max_size=6), scalars, max_size=4))
        else:
            parts.append(arrays())
    return st.tuples(*parts).map(lambda vals: cls(*vals))


ALL = sorted(m.FRAME_TYPES.values(), key=lambda c: c.__name__)


@pytest.mark.parametrize("cls", ALL, ids=lambda c: c.__name__)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_round_trip(cls: type[m.Frame], data: st.DataObject) -> None:
    f = data.draw(strategy_for(cls))
    back = m.decode(m.encode(f))
    assert type(back) is cls
    assert back == f
    for field in dataclasses.fields(cls):
        a, b = getattr(f, field.name), getattr(back, field.name)
        if isinstance(a, np.ndarray):
            assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def test_big_endian_arrays_come_back_little_endian_with_same_values() -> None:
    arr = np.arange(5, dtype=">f8")
    f = m.Path(1, 2, arr, np.zeros(5), float("nan"), 3)
    back = m.decode(m.encode(f))
    assert isinstance(back, m.Path)
    assert back.x.dtype == np.dtype("<f8") and np.array_equal(back.x, arr)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_arbitrary_bytes_raise_only_codec_error(data: bytes) -> None:
    try:
        m.decode(data)
    except m.CodecError:
        pass


def test_unknown_tag_and_wrong_fields_raise_codec_error() -> None:
    with pytest.raises(m.CodecError, match="unknown frame type tag 'Nope'"):
        m.decode(msgpack.packb(["Nope", [1, 2]]))
    with pytest.raises(m.CodecError, match="expected 4 fields"):
        m.decode(msgpack.packb(["CmdVel", [1, 2]]))
    with pytest.raises(m.CodecError, match=r"CmdVel.v: expected float"):
        m.decode(msgpack.packb(["CmdVel", [1, 2, "fast", 0.0]]))
    with pytest.raises(m.CodecError, match="seq: expected int"):
        m.decode(msgpack.packb(["CmdVel", [1, True, 0.0, 0.0]]))
    bad_array = msgpack.ExtType(1, msgpack.packb(["<f4", [3], b"\x00" * 5]))
    with pytest.raises(m.CodecError, match="ndarray"):
        m.decode(msgpack.packb(["Path", [1, 2, bad_array, bad_array, 0.0, 0]]))
    obj_array = msgpack.ExtType(1, msgpack.packb(["|O", [1], b"\x00" * 8]))
    with pytest.raises(m.CodecError):
        m.decode(msgpack.packb(["Path", [1, 2, obj_array, obj_array, 0.0, 0]]))


def test_frames_are_frozen_and_slotted() -> None:
    f = m.CmdVel(1, 2, 0.1, 0.2)
    with pytest.raises(dataclasses.FrozenInstanceError):
        f.v = 1.0  # type: ignore[misc]
    assert not hasattr(f, "__dict__")
    assert f.replace(v=0.5).v == 0.5


@pytest.mark.parametrize("arr", [
    np.arange(-5, 5, dtype=np.int8).reshape(2, 5), np.zeros((400, 400), dtype=np.int8),
    np.linspace(0, 1, 7), np.array(2.5), np.zeros(0, dtype=np.float32),
    np.zeros((0, 3), dtype=np.int8),
    np.arange(12, dtype=">i8").reshape(3, 4), np.asfortranarray(np.arange(6.0).reshape(2, 3)),
    np.array([True, False]), np.arange(10, dtype=np.uint16)[::3]])
def test_arrays_encode_as_their_bytes_did(arr: np.ndarray) -> None:
    """The codec packs an array's own buffer (no ``tobytes`` copy) into the same bytes as the
    copy gave: recordings and frame equality are unchanged."""
    f = m.GridMap(1, 2, arr, 0.0, 0.0, 0.05, 3) if arr.dtype == np.int8 and arr.ndim == 2 \
        else m.Particles(1, 2, arr, arr, arr, arr)
    c = arr if arr.flags.c_contiguous else arr.copy(order="C")
    dt = c.dtype.newbyteorder("<") if c.dtype.byteorder == ">" else c.dtype
    c = c.astype(dt, copy=False)
    ext = msgpack.ExtType(1, msgpack.packb([dt.str, list(c.shape), c.tobytes()],
                                           use_bin_type=True))
    values = [ext if isinstance(v, np.ndarray) else v for v in m.encode_payload(f)]
    assert m.encode(f) == msgpack.packb([f.TAG, values], use_bin_type=True)
