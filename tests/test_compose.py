"""compose.yaml: every command it runs exists in the CLI; references resolve; the image is ours."""

import pathlib
import shlex

import pytest
import yaml

from services.cli import build_parser

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def compose():
    return yaml.safe_load((ROOT / "compose.yaml").read_text())


def test_every_walkweigh_command_in_compose_parses(compose):
    parser = build_parser()
    seen = 0
    for name, svc in compose["services"].items():
        if svc.get("image", "").startswith("eclipse/zenoh"):
            continue
        cmd = svc["command"]
        argv = cmd if isinstance(cmd, list) else shlex.split(cmd)
        args = parser.parse_args(argv)  # exits (fails the test) on an unknown command or flag
        assert args.command == name
        seen += 1
    assert seen == 4


def test_the_four_services_and_a_router_are_there(compose):
    services = compose["services"]
    assert {"router", "acquire", "segment", "estimate", "store"} <= set(services)
    for name in ("acquire", "segment", "estimate", "store"):
        svc = services[name]
        assert "router" in svc["depends_on"]
        assert svc["restart"] == "unless-stopped"
        assert svc["environment"]["WALKWEIGH_BUS_CONNECT"] == "tcp/router:7447"
        for vol in svc["volumes"]:
            source = vol.split(":")[0]
            assert source in compose["volumes"] or source.startswith("./")
    assert services["acquire"]["devices"]
    assert services["router"]["image"].endswith("1.10.2"), "pin the router to the binding's version"


def test_dockerfile_runs_the_cli():
    text = (ROOT / "Dockerfile").read_text()
    assert 'ENTRYPOINT ["walkweigh"]' in text
    assert "pip install" in text
