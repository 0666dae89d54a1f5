"""docker/: the compose file against the Compose Specification's schema, and our services' commands
against the project's own argument parser (there is no Docker engine to run them here)."""

import json
import re
import shlex
from pathlib import Path

import pytest
import yaml

jsonschema = pytest.importorskip("jsonschema")

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = ROOT / "docker" / "compose.yaml"
DOCKERFILE = ROOT / "docker" / "Dockerfile"
SCHEMA = ROOT / "tests" / "data" / "compose_spec.json"
OUR_IMAGE = "dclpp-dist:cpu"


def compose():
    return yaml.safe_load(COMPOSE.read_text())


def validator():
    schema = json.loads(SCHEMA.read_text())
    jsonschema.Draft201909Validator.check_schema(schema)
    return jsonschema.Draft201909Validator(schema)


def dockerfile_entrypoint():
    (line,) = [ln for ln in DOCKERFILE.read_text().splitlines() if ln.startswith("ENTRYPOINT")]
    return json.loads(line[len("ENTRYPOINT"):])


def our_services():
    return {name: svc for name, svc in compose()["services"].items()
            if svc.get("image") == OUR_IMAGE or "build" in svc}


def argv_of(service):
    entrypoint = service.get("entrypoint", dockerfile_entrypoint())
    command = service.get("command", [])
    split = shlex.split if isinstance(entrypoint, str) else list
    return split(entrypoint) + (shlex.split(command) if isinstance(command, str) else command)


def test_compose_file_is_valid_against_the_compose_schema():
    errors = sorted(validator().iter_errors(compose()), key=lambda e: list(e.path))
    assert not errors, "\n".join(f"{'/'.join(map(str, e.path))}: {e.message}" for e in errors)


def test_schema_rejects_a_broken_service():
    """The validation above is not vacuous: an unknown key and a wrong type are caught."""
    broken = compose()
    broken["services"]["actor"]["replicas_typo"] = 3
    broken["services"]["learner"]["ports"] = "7448"
    messages = [e.message for e in validator().iter_errors(broken)]
    assert any("replicas_typo" in m for m in messages)
    assert len(messages) >= 2


def test_services_and_volume():
    doc = compose()
    assert set(doc["services"]) == {"router", "learner", "actor"}
    router = doc["services"]["router"]
    assert router["image"].startswith("eclipse/zenoh")
    assert router["command"] == ["-l", "tcp/[::]:7447"]
    assert set(our_services()) == {"learner", "actor"}
    actor = doc["services"]["actor"]
    # `docker compose up --scale actor=N` needs replicas without fixed names or host ports.
    assert "container_name" not in actor and "ports" not in actor
    learner = doc["services"]["learner"]
    assert "runs" in doc["volumes"]
    assert "runs:/runs" in learner["volumes"]
    argv = argv_of(learner)
    assert argv[argv.index("--run-dir") + 1].startswith("/runs/")


@pytest.mark.parametrize("name", ["learner", "actor"])
def test_service_command_is_a_real_dclpp_dist_invocation(name, capsys):
    from dclpp_dist.cli import make_parser

    argv = argv_of(our_services()[name])
    assert argv[0] == "dclpp-dist", f"service {name} does not run dclpp-dist: {argv}"
    try:
        args = make_parser().parse_args(argv[1:])
    except SystemExit as exc:
        args, code = None, exc.code
    if args is None:
        err = capsys.readouterr().err.strip()
        pytest.fail(f"service {name}: `{shlex.join(argv)}` is rejected by the CLI (exit {code}):"
                    f" {err}. The `{argv[1]}` command must exist and accept these flags.")
    assert args.command == argv[1] and callable(args.handler)


def test_dockerfile_installs_cpu_torch_before_the_package():
    text = DOCKERFILE.read_text()
    assert re.search(r"^FROM python:3\.11-slim\s*$", text, re.M)
    torch = re.search(
        r"pip install torch==2\.13\.0 --index-url https://download\.pytorch\.org/whl/cpu", text)
    package = re.search(r"pip install /app", text)
    assert torch and package and torch.start() < package.start()
    assert "MPLBACKEND=Agg" in text and "OPENBLAS_NUM_THREADS=1" in text
    assert dockerfile_entrypoint() == ["dclpp-dist"]


def test_build_context_is_the_repository_root():
    build = our_services()["learner"]["build"]
    context = (COMPOSE.parent / build["context"]).resolve()
    assert context == ROOT and (context / build["dockerfile"]) == DOCKERFILE
    ignore = (DOCKERFILE.parent / "Dockerfile.dockerignore").read_text().split()
    assert ignore[ignore.index("*") + 1:].count("!dclpp_dist/") == 1
