import ast
import pathlib

import pytest

from shared import messages as m
from shared.keys import KEYS, SERVICES, TOPOLOGY, Kind, key_for_topic, scale_prefix

ROOT = pathlib.Path(__file__).resolve().parents[2]


def test_table_is_consistent():
    names = [k.name for k in TOPOLOGY]
    assert len(set(names)) == len(names)
    assert len({k.pattern for k in TOPOLOGY}) == len(TOPOLOGY)
    for k in TOPOLOGY:
        assert k.pattern.startswith("walkweigh/{farm}/")
        assert k.producer in (*SERVICES, "*")
        assert set(k.consumers) <= {*SERVICES, "view", "up"}
        assert k.message in m.MESSAGE_TYPES
        assert k.kind in (Kind.PUBLICATION, Kind.QUERY)


def test_concrete_keys_map_back_to_their_entry():
    for k in TOPOLOGY:
        topic = k.expr("hof", "waage1", service="store", tag="982000001088420")
        assert "{" not in topic
        assert key_for_topic(topic) is k
    assert key_for_topic("walkweigh/hof/waage1/unknown") is None


def test_scale_prefix_covers_every_scale_publication():
    prefix = scale_prefix("hof", "w1")[: -len("**")]
    for k in TOPOLOGY:
        if "{scale}" in k.pattern:
            assert k.expr("hof", "w1", service="x").startswith(prefix)


@pytest.mark.parametrize("bad", ["", "a/b", "a*", "x?y", "$z"])
def test_bad_key_chunks_are_rejected(bad):
    with pytest.raises(ValueError, match="not a valid key chunk"):
        KEYS["samples"].expr(bad, "w1")


def _keys_used(path: pathlib.Path) -> set[tuple[str, str]]:
    """(call, key name) pairs: which KEYS[...] each module publishes or subscribes."""
    tree = ast.parse(path.read_text())
    used = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            fn = node.func
            name = fn.attr if isinstance(fn, ast.Attribute) else getattr(fn, "id", "")
            for arg in ast.walk(node):
                if (isinstance(arg, ast.Subscript) and isinstance(arg.value, ast.Name)
                        and arg.value.id == "KEYS" and isinstance(arg.slice, ast.Constant)):
                    used.add((name, arg.slice.value))
    return used


@pytest.mark.parametrize("service", SERVICES)
def test_services_use_keys_as_the_table_says(service):
    used = _keys_used(ROOT / "services" / service / "service.py")
    assert used, f"{service} uses no key of the table"
    for call, name in used:
        key = KEYS[name]
        if call == "subscribe":
            assert service in key.consumers, f"{service} subscribes {name} but is not a listed consumer"
        if call == "Publisher" and key.producer != "*":
            assert key.producer == service, f"{service} publishes {name}, produced by {key.producer}"
        if call == "query":
            assert service in key.consumers
        if call == "declare_queryable":
            assert key.producer == service


def test_every_consumed_key_has_a_producer_that_publishes_it():
    published = set()
    for service in SERVICES:
        for call, name in _keys_used(ROOT / "services" / service / "service.py"):
            if call in ("Publisher", "declare_queryable"):
                published.add(name)
    # health is published by every service through shared.service.Health
    assert ("expr", "health") in _keys_used(ROOT / "shared" / "service.py")
    published.add("health")
    for k in TOPOLOGY:
        assert k.name in published, f"{k.name} has consumers but nobody produces it"


def test_a_star_stands_for_any_scale_but_no_chunk_may_hold_one():
    assert KEYS["recorded"].expr("hof", "*") == "walkweigh/hof/*/store/recorded"
    with pytest.raises(ValueError, match="not a valid key chunk"):
        KEYS["recorded"].expr("hof", "w*")
