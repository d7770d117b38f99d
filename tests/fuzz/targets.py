"""The fuzz ring's table: every decoder of outside bytes or text, its typed errors, its valid seeds
(made with the project's own encoders) and what an accepted input must satisfy.

One more decoder is one more ``Target`` (tests/fuzz/target.py) in ``targets()``: ``decode(data)``
takes the fuzzer's bytes (text decoders read them as UTF-8, bad sequences replaced), ``errors`` are
the only exceptions it may raise, ``check(data, result)`` asserts that an accepted input re-encodes
consistently (where the format allows), ``seeds()`` gives valid inputs to mutate, ``tokens`` are
dictionary entries the mutator may insert. The decoders live by kind in tests/fuzz/targets_wire.py
(jf1, GN, DENM), targets_bus.py (CAN, candump, co-simulation control, keys, pcap),
targets_config.py (configuration files and overrides, scenarios) and targets_security.py (IEEE
1609.2, revocation lists, credentials). Used by tests/unit/test_fuzz.py (10,000 inputs per decoder)
and bench/fuzz.py (100,000 and more, atheris when installed).
"""

from __future__ import annotations

from obu.core.config import ConfigError
from tests.fuzz.target import Target, _denm_broadcast_seeds
from tests.fuzz.targets_bus import (
    _asc_decode,
    _asc_seeds,
    _blf_check,
    _blf_decode,
    _blf_seeds,
    _can_in_check,
    _can_in_decode,
    _can_in_seeds,
    _can_out_check,
    _can_out_decode,
    _can_out_seeds,
    _candump_check,
    _candump_decode,
    _candump_seeds,
    _cosim_check,
    _cosim_decode,
    _cosim_seeds,
    _cycle_tag_check,
    _cycle_tag_decode,
    _datagram_check,
    _datagram_decode,
    _datagram_seeds,
    _ivc_key_check,
    _ivc_key_decode,
    _pcap_check,
    _pcap_decode,
    _pcap_seeds,
    _sealed_decode,
    _sealed_seeds,
)
from tests.fuzz.targets_config import (
    _OVERRIDE_TOKENS,
    _SCENARIO_TOKENS,
    _TOML_TOKENS,
    _config_check,
    _obu_toml_decode,
    _obu_toml_seeds,
    _overrides_decode,
    _overrides_seeds,
    _scenario_decode,
    _scenario_seeds,
    _scenario_set_decode,
    _scenario_set_seeds,
)
from tests.fuzz.targets_security import security_targets
from tests.fuzz.targets_wire import (
    _denm_check,
    _denm_decode,
    _denm_msg_check,
    _denm_msg_decode,
    _denm_seeds,
    _gn_check,
    _gn_decode,
    _gn_seeds,
    _jf1_check,
    _jf1_decode,
    _jf1_seeds,
    _split_check,
    _split_frames,
    _summary_check,
    _summary_decode,
    _summary_seeds,
)


# ---------------------------------------------------------------------- the table
def _errors() -> dict[str, tuple[type[BaseException], ...]]:
    import can

    from obu.wire.broadcast import BroadcastError
    from obu.wire.denm import DenmError
    from obu.wire.geonet import GeoNetError
    from obu.wire.ivc_base import BroadcastDecodeError
    from obu.wire.keyspace import ProtocolError
    from obu.wire.packet import PacketError
    from obu.wire.secprofile import SecuredError

    return {"packet": (PacketError,), "denm_broadcast": (BroadcastDecodeError,),
            "broadcast": (BroadcastError,),
            "geonet": (GeoNetError,), "denm": (DenmError,), "secured": (SecuredError,),
            "protocol": (ProtocolError,), "config": (ConfigError,), "can": (can.CanOperationError,),
            "pcap": (__import__("obu.io.pcap", fromlist=["PcapError"]).PcapError,)}


def targets() -> list[Target]:
    e = _errors()
    return [
        Target("jf1_packet", _jf1_decode, e["packet"], _jf1_seeds, _jf1_check),
        Target("denm_broadcast", _denm_decode, e["denm_broadcast"], _denm_broadcast_seeds, _denm_check),
        Target("gn_broadcast_frames", _split_frames, e["broadcast"], _denm_broadcast_seeds, _split_check),
        Target("gn_sender_summary", _summary_decode, e["broadcast"], _summary_seeds, _summary_check),
        Target("gn_frame", _gn_decode, e["geonet"], _gn_seeds, _gn_check),
        Target("denm_uper", _denm_msg_decode, e["denm"], _denm_seeds, _denm_msg_check),
        Target("can_vehicle_frames", _can_in_decode, (), _can_in_seeds, _can_in_check),
        Target("can_obu_frames", _can_out_decode, (), _can_out_seeds, _can_out_check),
        Target("can_udp_datagram", _datagram_decode, e["can"], _datagram_seeds, _datagram_check),
        Target("candump_log", _candump_decode, (), _candump_seeds, _candump_check,
               (b" (", b") vcan0 ", b"#", b"##", b"R", b"\n", b"0" * 20, b"1.5e400", b"FFFFFFFF")),
        Target("asc_log", _asc_decode, (), _asc_seeds, _candump_check,
               (b" Rx ", b" d ", b"base dec", b"CANFD", b"\n", b" 8 ", b"1.5e400", b"FFFFFFFFx")),
        Target("blf_log", _blf_decode, (ValueError,), _blf_seeds, _blf_check,
               (b"LOBJ", b"LOGG", b"\x0a\x00\x00\x00", b"\xff\xff\xff\x7f")),
        Target("cosim_control", _cosim_decode, e["protocol"], _cosim_seeds, _cosim_check),
        Target("cosim_sealed", _sealed_decode, e["protocol"], _sealed_seeds, _cosim_check),
        Target("ivc_key", _ivc_key_decode, e["protocol"],
               lambda: [b"ivc/road/0/12/7", b"ivc/A1/1/-3/4294967295", b"ivc/r/0/0/0"], _ivc_key_check,
               (b"/", b"-", b"+", b"_", b" ", b"0", b"*", b"\xd9\xa3", b"99999999999999999999")),
        Target("cycle_tag", _cycle_tag_decode, (), lambda: [bytes(8), (1500).to_bytes(8, "little")],
               _cycle_tag_check),
        Target("pcap", _pcap_decode, e["pcap"], _pcap_seeds, _pcap_check, max_len=16_384),
        Target("obu_toml", _obu_toml_decode, e["config"], _obu_toml_seeds, _config_check, _TOML_TOKENS),
        Target("obu_overrides", _overrides_decode, e["config"], _overrides_seeds, _config_check,
               _OVERRIDE_TOKENS),
        Target("scenario_toml", _scenario_decode, e["config"], _scenario_seeds, None, _SCENARIO_TOKENS),
        Target("scenario_overrides", _scenario_set_decode, e["config"], _scenario_set_seeds, None,
               _SCENARIO_TOKENS),
        *security_targets(),
    ]
