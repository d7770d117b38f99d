"""A Prediction's line, whose keys and used pairs are written from tables of pairs written before:
byte for byte json.dumps of its dict (sorted keys, compact, repr floats, the optional fields absent
when None), the second time as the first, and for values that are equal but not the same
(1 == 1.0 == True, 0.0 == -0.0); a value json.dumps refuses (NaN, inf) is refused the same way."""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from obu.core.events import Prediction, event_to_dict, to_json

_FLOAT = st.one_of(st.sampled_from([0.0, -0.0, 1.0, 2.5, -4.1, 1e300]), st.floats(-1e6, 1e6))
_ODD = st.one_of(st.sampled_from([math.nan, math.inf, -math.inf, True, False, 1, 0]), st.integers(-3, 3))
_NUM = st.one_of(_FLOAT, _ODD)
_INT = st.one_of(st.integers(0, 2**32), st.sampled_from([0, 1, True, False, 1.0]))


def _reference(p: Prediction) -> str:
    return json.dumps(event_to_dict(p), sort_keys=True, separators=(",", ":"), allow_nan=False)


def _check(p: Prediction) -> None:
    try:
        ref = _reference(p)
    except ValueError:
        for _ in range(2):
            with pytest.raises(ValueError):
                to_json(p)
        return
    assert to_json(p) == ref and to_json(p) == ref


@settings(max_examples=400, deadline=None)
@given(scalars=st.lists(st.one_of(_FLOAT, _FLOAT, _ODD), min_size=7, max_size=7),
       opt=st.lists(st.one_of(st.none(), _FLOAT, _ODD), min_size=4, max_size=4),
       ints=st.lists(st.one_of(st.integers(-5, 2**40), _ODD), min_size=3, max_size=3),
       front_id=st.one_of(st.none(), st.integers(0, 63), st.booleans()),
       keys=st.lists(st.tuples(_INT, _INT), max_size=8),
       used=st.one_of(st.none(), st.lists(st.tuples(_NUM, _NUM), max_size=8)),
       as_list=st.booleans())
def test_prediction_lines_equal_json_dumps(scalars, opt, ints, front_id, keys, used, as_list):
    seq = list if as_list else tuple
    p = Prediction(scalars[0], ints[0], scalars[1], scalars[2], scalars[3], ints[1], seq(keys), scalars[4],
                   scalars[5], ints[2], scalars[6], opt[0], opt[1], opt[2], front_id, opt[3],
                   None if used is None else seq(used))
    _check(p)


def test_equal_pairs_of_other_types_are_written_as_json_writes_them():
    base = dict(t_s=1.0, front=1, x_ref_m=10.0, t_ref_s=0.5, c_mps=-4.0, n=2, x_m=5.0, v_mps=30.0,
                carriageway=0,
                gap_m=5.0, d_hat_m=None, t_hat_s=None, x_meet_m=None)
    lines = []
    for keys, used in ((((1, 2), (3, 0)), ((1.0, 2.0), (0.0, 7.5))),
                       (((True, 2), (3, False)), ((1, 2), (-0.0, 7.5))),
                       (((1, 2), (3, 0)), ((1.0, 2.0), (0.0, 7.5)))):
        p = Prediction(**base, keys=keys, used=used)
        _check(p)
        lines.append(to_json(p))
    # by hand: the second line has true/false keys, int times and the negative zero
    assert '"keys":[[true,2],[3,false]]' in lines[1] and '"used":[[1,2],[-0.0,7.5]]' in lines[1]
    assert '"keys":[[1,2],[3,0]]' in lines[2] and '"used":[[1.0,2.0],[0.0,7.5]]' in lines[2]
    assert lines[0] == lines[2]
    # the optional fields: absent when None, in their sorted places when not
    p = Prediction(**base, keys=((1, 2),), used=None, front_id=3, position_sd_m=2.5)
    _check(p)
    assert to_json(p).startswith('{"c_mps":-4.0,"carriageway":0,"d_hat_m":null,"front":1,"front_id":3,'
                                 '"gap_m":5.0,"keys":[[1,2]],"kind":"prediction","n":2,"position_sd_m":2.5,')
