"""Mutual TLS on loopback, with certificates made in the test: without the right one, nothing passes."""

import subprocess
import time

import pytest
import zenoh
from conftest import free_port, poll

from shared import bus
from shared.config import BusSettings


def _openssl(*args, cwd):
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


def _ca(d, name):
    _openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{name}.key", "-out", f"{name}.pem",
             "-days", "2", "-subj", f"/CN={name}", cwd=d)


def _cert(d, name, ca):
    (d / "san.ext").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    _openssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{name}.key", "-out", f"{name}.csr",
             "-subj", "/CN=localhost", cwd=d)
    _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", f"{ca}.pem", "-CAkey", f"{ca}.key",
             "-CAcreateserial", "-out", f"{name}.pem", "-days", "2", "-extfile", "san.ext", cwd=d)


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    d = tmp_path_factory.mktemp("pki")
    _ca(d, "farm-ca")
    _ca(d, "rogue-ca")
    _cert(d, "router", "farm-ca")
    _cert(d, "scale", "farm-ca")
    _cert(d, "office", "farm-ca")
    _cert(d, "intruder", "rogue-ca")
    return d


def _client(pki, ep, name, timeout_s=3.0):
    kw = {"tls_cert": str(pki / f"{name}.pem"), "tls_key": str(pki / f"{name}.key")} if name else {}
    return bus.open_session(BusSettings(mode="client", connect=(ep,), listen=(), connect_timeout_s=timeout_s,
                                        tls_root_ca=str(pki / "farm-ca.pem"), **kw))


def test_only_nodes_with_a_certificate_of_the_farm_ca_take_part(pki, hub_endpoint):
    ep = hub_endpoint.replace("tcp/127.0.0.1", "tls/localhost")
    router = bus.open_session(BusSettings(mode="router", listen=(ep,), connect=(),
                                          tls_root_ca=str(pki / "farm-ca.pem"),
                                          tls_cert=str(pki / "router.pem"), tls_key=str(pki / "router.key")))
    scale = _client(pki, ep, "scale")
    office = _client(pki, ep, "office")
    try:
        got = []
        office.declare_subscriber("walkweigh/hof/**", lambda s: got.append(s.payload.to_bytes()))
        assert poll(lambda: (scale.put("walkweigh/hof/w1/weights", b"ok"), bool(got))[1])

        for intruder in ("intruder", None):
            # A certificate from another CA, or none at all: the router refuses the link, so the
            # client cannot even open a session: it can neither publish nor subscribe.
            with pytest.raises(zenoh.ZError):
                _client(pki, ep, intruder, timeout_s=2.0)

        # A plain-TCP connection to the TLS port is no way in either.
        plain = ep.replace("tls/localhost", "tcp/127.0.0.1")
        with pytest.raises(zenoh.ZError):
            bus.open_session(BusSettings(mode="client", connect=(plain,), listen=(), connect_timeout_s=2.0))
        n = len(got)
        scale.put("walkweigh/hof/w1/weights", b"after")
        assert poll(lambda: len(got) == n + 1)
        assert set(got) == {b"ok", b"after"}
    finally:
        for s in (scale, office, router):
            s.close()


def test_the_deployed_access_policy_keeps_remote_nodes_read_only(pki, tmp_path, hub_endpoint):
    """deploy/zenoh-router-tls.json5's policy, with this test's certificates and ports."""
    import json
    import pathlib

    text = (pathlib.Path(__file__).resolve().parents[2] / "deploy" / "zenoh-router-tls.json5").read_text()
    for name in ("farm-ca.pem", "router.pem", "router.key"):
        text = text.replace(f"/certs/{name}", str(pki / name))
    tcp_ep = hub_endpoint
    # a port of its own: the TCP port + 1, as before, may be taken (a client's local port)
    tls_port = next(p for p in iter(free_port, None) if p != int(tcp_ep.rsplit(":", 1)[1]))
    tls_ep = f"tls/localhost:{tls_port}"
    text = text.replace('"tcp/0.0.0.0:7447", "tls/0.0.0.0:7448"', json.dumps(tcp_ep) + ", " + json.dumps(tls_ep))
    conf = tmp_path / "router.json5"
    conf.write_text(text)
    router = bus.open_session(BusSettings(mode="router", zenoh_config=str(conf), listen=(tcp_ep, tls_ep),
                                          connect=(), tls_root_ca=str(pki / "farm-ca.pem"),
                                          tls_cert=str(pki / "router.pem"), tls_key=str(pki / "router.key")))
    local = bus.open_session(BusSettings(mode="client", connect=(tcp_ep,), listen=(), connect_timeout_s=3.0))
    office = _client(pki, tls_ep, "office")
    try:
        at_office, at_local = [], []
        office.declare_subscriber("walkweigh/**", lambda s: at_office.append(str(s.key_expr)))
        local.declare_subscriber("walkweigh/**",
                                 lambda s: at_local.append((str(s.key_expr), s.payload.to_bytes())))
        # The office reads what the scale publishes ...
        assert poll(lambda: (local.put("walkweigh/hof/w1/weights", b"612"), bool(at_office))[1])
        # ... but what it publishes itself never gets past the router.
        for _ in range(10):
            office.put("walkweigh/hof/w1/raw/samples", b"forged")
            office.put("walkweigh/hof/w1/weights", b"forged")
            time.sleep(0.02)
        local.put("walkweigh/hof/w1/health/store", b"marker")
        assert poll(lambda: ("walkweigh/hof/w1/health/store", b"marker") in at_local)
        assert not [m for m in at_local if m[1] == b"forged"], "a remote node published through the router"
    finally:
        for s in (office, local, router):
            s.close()
