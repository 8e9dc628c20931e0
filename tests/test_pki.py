"""Issue #9 without a network: the certificates, the generated access control and Zenoh
configs, the share of one node, and the one-line errors of a bad key directory."""

from __future__ import annotations

import datetime as dt
import json
import re
import stat
from pathlib import Path
from typing import Any

import pytest
import zenoh
from cryptography import x509
from cryptography.x509.oid import NameOID

from cloudwing.common.acl import GRANTS, router_acl
from cloudwing.common.errors import ConfigError
from cloudwing.common.pki import ROLES, TlsFiles, common_name, reissue, write_pki
from cloudwing.common.transport import ZenohOptions
from tests.distributed import cloudwing


def _cert(path):
    return x509.load_pem_x509_certificate(path.read_bytes())


def test_one_certificate_per_node_from_one_ca_with_its_role_and_uav_in_the_name(tmp_path):
    write_pki(tmp_path, "uav7", ("relay.example", "10.0.0.2"), ca_name="abc")
    tls = tmp_path / "tls"
    ca = _cert(tls / "ca.pem")
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    for role in ROLES:
        c = _cert(tls / f"{role}.pem")
        cn = c.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value
        assert cn == common_name(role, "uav7")
        assert c.issuer == ca.subject
        c.verify_directly_issued_by(ca)             # signed by the flight's CA
        assert stat.S_IMODE((tls / f"{role}-key.pem").stat().st_mode) == 0o600
    assert common_name("uav", "uav7") == "uav.uav7"
    assert common_name("operator", "uav7") == "operator"
    sans = _cert(tls / "router.pem").extensions.get_extension_for_class(
        x509.SubjectAlternativeName).value
    assert {str(n.value) for n in sans} == {"localhost", "127.0.0.1", "relay.example",
                                            "10.0.0.2"}
    assert stat.S_IMODE((tls / "ca-key.pem").stat().st_mode) == 0o600
    now = dt.datetime.now(dt.UTC)
    reissue(tmp_path, "uav", "uav7", not_before=now - dt.timedelta(days=2),
            not_after=now - dt.timedelta(days=1))
    assert _cert(tls / "uav.pem").not_valid_after_utc < now
    _cert(tls / "uav.pem").verify_directly_issued_by(ca)
    with pytest.raises(ConfigError, match="valid-days"):
        write_pki(tmp_path / "x", "uav7", valid_days=0)


def test_the_access_control_denies_by_default_and_stays_under_each_uav():
    acl = router_acl(["uav1", "uav2"])
    assert acl["enabled"] and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    assert all(r["permission"] == "allow" for r in rules.values())
    for pol in acl["policies"]:
        (subject,) = pol["subjects"]
        uav = subject.split("@")[1]
        for rid in pol["rules"]:
            assert all(k.startswith(f"cloudwing/{uav}/") for k in rules[rid]["key_exprs"])
    subjects = {s["id"]: s["cert_common_names"] for s in acl["subjects"]}
    assert subjects["uav.uav1@uav1"] == ["uav.uav1"]

    def matches(key: str, pattern: str) -> bool:       # Zenoh's: * within one chunk
        rx = re.escape(pattern).replace(r"\*\*", ".*").replace(r"\*", "[^/]*")
        return re.fullmatch(rx, key) is not None

    def may(role: str, flow: str, msg: str, key: str) -> bool:
        return any(f == flow and msg in m and any(matches(key, k) for k in ks)
                   for f, m, ks in GRANTS[role])
    # who may put where: only the relay on rx keys, each node on its own tx keys
    assert may("uav", "ingress", "put", "uav/tx/sensors")
    assert not may("uav", "ingress", "put", "cloud/tx/control")
    assert not may("uav", "ingress", "put", "uav/rx/control")
    assert not may("cloud", "ingress", "put", "cloud/rx/sensors")
    assert may("relay", "ingress", "put", "uav/rx/control")
    for role, grants in GRANTS.items():
        for flow, messages, keys in grants:
            if flow == "ingress" and "put" in messages and role != "relay":
                assert not any("/rx/" in k or k.startswith("rx/") for k in keys), role
            if flow == "ingress" and "query" in messages:     # a joining shard asks (#10)
                assert (role, keys) in (("operator", ["relay/control", "cloud/control"]),
                                        ("cloud", ["cloud/handover"])), role
    assert not may("uav", "ingress", "liveliness_token", "alive/f1/cloud")
    assert may("uav", "ingress", "liveliness_token", "alive/f1/uav")
    assert may("operator", "ingress", "query", "relay/control")
    assert may("cloud", "ingress", "declare_queryable", "cloud/control")   # cloud set (#10)
    assert not may("uav", "ingress", "declare_queryable", "cloud/control")
    assert may("cloud", "ingress", "query", "cloud/handover")
    assert not may("uav", "ingress", "query", "cloud/handover")
    assert not may("operator", "ingress", "query", "cloud/handover")
    assert may("cloud", "ingress", "liveliness_token", "alive/f1/standby")
    assert not may("uav", "ingress", "liveliness_token", "alive/f1/standby")


def test_the_generated_configs_are_valid_zenoh_configs_and_match_the_keys(tmp_path):
    d = tmp_path / "k"
    out = cloudwing("keys", "--out", str(d), "--host", "10.1.2.3")
    assert out.returncode == 0, out.stderr
    for name in ("router", "uav", "cloud", "relay", "operator"):
        conf = zenoh.Config.from_file(str(d / "zenoh" / f"{name}.json5"))   # Zenoh's parser
        tls = json.loads(conf.get_json("transport/link/tls"))
        assert tls["enable_mtls"] is True
        for k, v in tls.items():
            if v is not None and k.endswith(("certificate", "private_key")):
                assert (d / "tls").resolve() in Path(v).parents, v
    router = zenoh.Config.from_file(str(d / "zenoh" / "router.json5"))
    def set_only(x: Any) -> Any:                   # Zenoh fills in unset fields as null
        if isinstance(x, dict):
            return {k: set_only(v) for k, v in x.items() if v is not None}
        return [set_only(v) for v in x] if isinstance(x, list) else x
    assert set_only(json.loads(router.get_json("access_control"))) == router_acl(["uav1"])
    # the nodes' own settings from --keys: TLS endpoints only
    opts = ZenohOptions(connect=("tcp/10.1.2.3:7447",), tls=TlsFiles.of(d, "uav"))
    with pytest.raises(ConfigError, match="use tls/10.1.2.3:7447"):
        opts.config()
    ok = ZenohOptions(connect=("tls/10.1.2.3:7447",), tls=TlsFiles.of(d, "uav")).config()
    assert json.loads(ok.get_json("transport/link/tls/connect_certificate")).endswith("uav.pem")


def test_a_node_s_share_leaves_the_other_secrets_behind(tmp_path):
    d, share = tmp_path / "k", tmp_path / "relay-host"
    assert cloudwing("keys", "--out", str(d)).returncode == 0
    out = cloudwing("keys", "--from", str(d), "--for", "relay", "--out", str(share))
    assert out.returncode == 0, out.stderr
    files = {str(p.relative_to(share)) for p in share.rglob("*") if p.is_file()}
    assert "link.key" not in files and "tls/ca-key.pem" not in files
    assert "tls/uav-key.pem" not in files and "tls/router-key.pem" in files
    assert "zenoh/router.json5" in files
    uav = cloudwing("keys", "--from", str(d), "--for", "uav", "--out", str(tmp_path / "u"))
    assert uav.returncode == 0
    assert not (tmp_path / "u" / "operator.key").exists()
    assert (tmp_path / "u" / "tls" / "uav.pem").read_bytes() == (d / "tls/uav.pem").read_bytes()
    again = cloudwing("keys", "--from", str(d), "--for", "uav", "--out", str(tmp_path / "u"))
    assert again.returncode == 2 and "--force" in again.stderr
    nofrom = cloudwing("keys", "--for", "uav", "--out", str(tmp_path / "v"))
    assert nofrom.returncode == 2 and "--from" in nofrom.stderr


def test_a_key_directory_without_certificates_is_one_line_naming_the_file(tmp_path):
    d = tmp_path / "k"
    assert cloudwing("keys", "--out", str(d)).returncode == 0
    (d / "tls" / "cloud.pem").unlink()
    out = cloudwing("cloud", "--keys", str(d), "--max-ticks", "1")
    assert out.returncode == 2 and "cloud.pem" in out.stderr and "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1, out.stderr
    notls = cloudwing("cloud", "--keys", str(d), "--max-ticks", "1", "--no-tls",
                      "--connect", "tcp/127.0.0.1:1", "--wait-for-router-s", "0")
    assert "WARNING: --no-tls" in notls.stderr and "cloud.pem" not in notls.stderr


def test_a_node_with_keys_never_listens_or_dials_in_the_clear(tmp_path):
    """Endpoints keyed by mode in a config file are checked too; a node with keys that is
    not the router listens nowhere; peers (which link to each other past the router's
    access control) are refused."""
    d = tmp_path / "k"
    assert cloudwing("keys", "--out", str(d)).returncode == 0
    f = tmp_path / "modes.json5"
    f.write_text('{connect: {endpoints: {client: ["tcp/127.0.0.1:1"]}}}')
    opts = ZenohOptions(config_file=str(f), tls=TlsFiles.of(d, "uav"))
    with pytest.raises(ConfigError, match="use tls/127.0.0.1:1"):
        opts.config()
    conf = ZenohOptions(connect=("tls/127.0.0.1:1",), tls=TlsFiles.of(d, "uav")).config()
    assert json.loads(conf.get_json("listen/endpoints")) == []
    peer = cloudwing("uav", "--keys", str(d), "--mode", "peer", "--duration-s", "1")
    assert peer.returncode == 2 and "--mode" in peer.stderr and "Traceback" not in peer.stderr
    for bad in (["--valid-days", "inf"], ["--valid-days", "0"], ["--host", "héllo/x"],
                ["--host", ""], ["--host", "tls/1.2.3.4:7447"]):
        out = cloudwing("keys", "--out", str(tmp_path / "bad"), *bad)
        assert out.returncode == 2 and "Traceback" not in out.stderr, (bad, out.stderr)
        assert not (tmp_path / "bad").exists(), bad          # nothing half-made
    v6 = cloudwing("keys", "--out", str(tmp_path / "v6"), "--host", "[::1]")
    assert v6.returncode == 0 and "names localhost, 127.0.0.1, ::1" in v6.stdout, v6.stdout
