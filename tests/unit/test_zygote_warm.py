"""``obu.cosim.zygote.warm``: what it builds before the forks is what a station's opening then
finds built (the run's wire format, the trust anchors' parse and ECDSA verdicts)."""

from __future__ import annotations

from pathlib import Path

import pytest

from obu.core.config import ObuConfig
from obu.core.crl_check import apply_crl
from obu.core.verify import TrustStore
from obu.cosim.zygote import warm
from obu.io.configfile import DEFAULT_OBU_CONFIG_PATH
from obu.wire.ivc_denm import _denm_wire, denm_wire_of
from obu.wire.secbackend import shared_backend
from obu.wire.seccert import parse_certificate
from simbridge.cosim import full_obu_tree
from simbridge.pki import build_pki
from simbridge.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]


def test_a_station_opening_after_warm_builds_no_wire_and_verifies_no_anchor() -> None:
    tree = full_obu_tree(load_scenario(ROOT / "config" / "scenarios" / "paper.toml"))
    config = ObuConfig.from_tree(tree, base_dir=DEFAULT_OBU_CONFIG_PATH.parent)
    pki = build_pki(424_242, b"\x5a" * 16, (), 0)  # anchors no other test has shown this backend
    crl = pki.issue_crl(1_000_000)
    _denm_wire.cache_clear()
    backend = shared_backend()
    before = backend.ecdsa_verifications
    warm({"obu_tree": tree, "root": pki.root.encoded.hex(), "aa": pki.aa.encoded.hex(), "crl": crl.hex()})
    assert backend.ecdsa_verifications == before + 3  # root self-signed, AA by root, the list by root
    built = _denm_wire.cache_info().misses
    # what Credentials.gate does at a station's opening
    denm_wire_of(config)
    root, aa = parse_certificate(pki.root.encoded), parse_certificate(pki.aa.encoded)
    assert apply_crl(TrustStore(root, (aa,), backend), crl) is None
    assert _denm_wire.cache_info().misses == built
    assert backend.ecdsa_verifications == before + 3


def test_a_warm_request_of_another_shape_is_an_error() -> None:
    with pytest.raises(ValueError):
        warm({"obu_tree": [1, 2]})
