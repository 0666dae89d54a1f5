"""docker/: the compose files against the Compose Specification's schema, and our services' commands
against the project's own argument parser (no Docker engine needed; the stack itself runs in
tests/integration/test_docker_stack.py)."""

import json
import re
import shlex
from pathlib import Path

import pytest
import yaml

jsonschema = pytest.importorskip("jsonschema")

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = ROOT / "docker" / "compose.yaml"
LOOPBACK = ROOT / "docker" / "compose.loopback.yaml"
ACL = ROOT / "docker" / "compose.acl.yaml"
DOCKERFILE = ROOT / "docker" / "Dockerfile"
SCHEMA = ROOT / "tests" / "data" / "compose_spec.json"
OUR_IMAGE = "dclpp-dist:cpu"


def compose():
    return yaml.safe_load(COMPOSE.read_text())


def loopback():
    return yaml.safe_load(LOOPBACK.read_text())


def interpolate(text: str, env: dict | None = None) -> str:
    """Compose's `${VAR:-default}` with `env` (defaults where unset)."""
    env = env or {}
    return re.sub(r"\$\{(\w+):-([^}]*)\}", lambda m: env.get(m.group(1), m.group(2)), text)


def validator():
    schema = json.loads(SCHEMA.read_text())
    jsonschema.Draft201909Validator.check_schema(schema)
    return jsonschema.Draft201909Validator(schema)


def dockerfile_entrypoint():
    (line,) = [ln for ln in DOCKERFILE.read_text().splitlines() if ln.startswith("ENTRYPOINT")]
    return json.loads(line[len("ENTRYPOINT") :])


def our_services():
    return {
        name: svc
        for name, svc in compose()["services"].items()
        if svc.get("image") == OUR_IMAGE or "build" in svc
    }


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
    assert set(our_services()) == {"router", "learner", "actor"}, "one image for the whole stack"
    router = doc["services"]["router"]
    assert argv_of(router)[1:] == ["router", "--listen", "tcp/0.0.0.0:7447"]
    assert router["ports"] == ["${DCLPP_ROUTER_PORT:-7447}:7447"]
    actor = doc["services"]["actor"]
    # `docker compose up --scale actor=N` needs replicas without fixed names or host ports.
    assert "container_name" not in actor and "ports" not in actor
    assert argv_of(actor)[argv_of(actor).index("--actor-id-base") + 1] == "auto"
    learner = doc["services"]["learner"]
    assert "runs" in doc["volumes"]
    assert "runs:/runs" in learner["volumes"]
    argv = argv_of(learner)
    assert argv[argv.index("--run-dir") + 1].startswith("/runs/")
    # A restart (policy, or down then up) continues the run instead of refusing its run dir.
    assert "--auto-resume" in argv and learner["restart"] == "on-failure"
    for name in ("learner", "actor"):
        argv = argv_of(doc["services"][name])
        assert argv[argv.index("--connect") + 1] == "tcp/router:7447"


@pytest.mark.parametrize("doc", [compose, loopback])
def test_each_stack_has_its_own_run_id(doc):
    """Learner and actors take the run id (and the learner its run dir) from DCLPP_RUN_ID: two
    stacks with their own DCLPP_RUN_ID share no key expression, even on one router."""
    services = doc()["services"]
    for name in ("learner", "actor"):
        argv = [interpolate(a, {"DCLPP_RUN_ID": "stack-b"}) for a in argv_of(services[name])]
        assert argv[argv.index("--run-id") + 1] == "stack-b", name
        default = [interpolate(a) for a in argv_of(services[name])]
        assert default[default.index("--run-id") + 1] == "default", name
    argv = [interpolate(a, {"DCLPP_RUN_ID": "stack-b"}) for a in argv_of(services["learner"])]
    assert argv[argv.index("--run-dir") + 1] == "/runs/stack-b"


def test_loopback_override_is_valid_and_only_changes_endpoints():
    errors = list(validator().iter_errors(loopback()))
    assert not errors, [e.message for e in errors]
    base, over = compose()["services"], loopback()["services"]
    assert set(over) == set(base) | {"router-loopback"}
    router_ep = "tcp/127.0.0.1:${DCLPP_ROUTER_PORT:-7447}"
    for name, service in over.items():
        assert service["network_mode"] == "host", name
    # compose.yaml's router has a published port, which host networking refuses: it never starts.
    assert over["router"]["scale"] == 0
    stand_in = over["router-loopback"]
    assert stand_in["image"] == base["router"]["image"] and stand_in["init"] is True
    assert stand_in["restart"] == base["router"]["restart"]
    assert "ports" not in stand_in
    commands = {"router-loopback": (stand_in["command"], base["router"]["command"])}
    for name in ("learner", "actor"):
        assert set(over[name]) == {"network_mode", "command", "depends_on"}, name
        assert over[name]["depends_on"] == ["router-loopback"]
        commands[name] = (over[name]["command"], base[name]["command"])
    for name, (command, base_command) in commands.items():
        expected = [
            router_ep if arg in ("tcp/router:7447", "tcp/0.0.0.0:7447") else arg
            for arg in base_command
        ]
        assert command == expected, f"{name}: loopback command drifted from compose.yaml"
        argv = [interpolate(a, {"DCLPP_ROUTER_PORT": "17447"}) for a in command]
        for flag, value in zip(argv, argv[1:]):
            if flag in ("--listen", "--connect"):
                assert value.startswith("tcp/127.0.0.1:"), f"{name}: {flag} {value} leaves loopback"
        if name == "router-loopback":
            assert argv == ["router", "--listen", "tcp/127.0.0.1:17447"]
        else:
            assert argv[argv.index("--connect") + 1] == "tcp/127.0.0.1:17447"


def test_acl_override_only_adds_the_zenoh_configs_and_their_mounts():
    """compose.acl.yaml repeats each command of compose.yaml with `--zenoh-config` appended (the
    router's from the image's configs/zenoh/, the others' mounted from DCLPP_ZENOH_DIR), and
    mounts the three files the user filled in, read-only."""
    over = yaml.safe_load(ACL.read_text())
    errors = list(validator().iter_errors(over))
    assert not errors, [e.message for e in errors]
    base, over = compose()["services"], over["services"]
    assert set(over) == {"router", "learner", "actor"}
    inside = {
        "router": "configs/zenoh/router-acl.json5",
        "learner": "/etc/dclpp/learner.json5",
        "actor": "/etc/dclpp/actor.json5",
    }
    mounted = {
        "router": "/etc/dclpp/zenoh-users.txt",
        "learner": "/etc/dclpp/learner.json5",
        "actor": "/etc/dclpp/actor.json5",
    }
    for name, service in over.items():
        assert set(service) == {"command", "volumes"}, name
        assert service["command"] == [*base[name]["command"], "--zenoh-config", inside[name]], name
        assert (ROOT / inside["router"]).is_file()
        ours = [v for v in service["volumes"] if v not in base[name].get("volumes", [])]
        assert len(ours) == 1 and ours[0].endswith(f":{mounted[name]}:ro"), service["volumes"]
        assert ours[0].startswith("${DCLPP_ZENOH_DIR:?"), "a missing folder must stop compose"
        assert base[name].get("volumes", []) == [v for v in service["volumes"] if v not in ours]
    # The router's dictionary is where the shipped router config reads it.
    assert f'dictionary_file: "{mounted["router"]}"' in (ROOT / inside["router"]).read_text()


@pytest.mark.parametrize("name", ["router", "learner", "actor"])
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
        pytest.fail(
            f"service {name}: `{shlex.join(argv)}` is rejected by the CLI (exit {code}):"
            f" {err}. The `{argv[1]}` command must exist and accept these flags."
        )
    assert args.command == argv[1] and callable(args.handler)


def test_dockerfile_installs_cpu_torch_before_the_package():
    text = DOCKERFILE.read_text()
    # The base is a build argument whose default stays the public Python image.
    assert re.search(r"^ARG BASE_IMAGE=python:3\.11-slim\s*$", text, re.M)
    assert re.findall(r"^FROM (\S+)", text, re.M) == ["${BASE_IMAGE}", "${BASE_IMAGE}"]
    torch = re.search(
        r"pip install torch==2\.13\.0 --index-url https://download\.pytorch\.org/whl/cpu", text
    )
    offline_torch = re.search(r"pip install --no-index --find-links /wheels torch==2\.13\.0", text)
    package = re.search(r"pip install /src", text)
    offline_package = re.search(r"pip install --no-index --find-links /wheels /src", text)
    assert torch and offline_torch and package and offline_package
    assert max(torch.start(), offline_torch.start()) < min(package.start(), offline_package.start())
    assert "MPLBACKEND=Agg" in text and "OPENBLAS_NUM_THREADS=1" in text
    assert dockerfile_entrypoint() == ["dclpp-dist"]


def test_build_context_is_the_repository_root():
    build = our_services()["learner"]["build"]
    context = (COMPOSE.parent / build["context"]).resolve()
    assert context == ROOT and (context / build["dockerfile"]) == DOCKERFILE
    ignore = (DOCKERFILE.parent / "Dockerfile.dockerignore").read_text().split()
    allowed = ignore[ignore.index("*") + 1 :]
    assert allowed.count("!dclpp_dist/") == 1 and "!docker/wheelhouse/" in allowed
    # Every path the Dockerfile copies is allowed into the context (and build.sh's tar holds it).
    copied = re.findall(r"^COPY (?!--from)(.+?) \S+$", DOCKERFILE.read_text(), re.M)
    build_sh = (DOCKERFILE.parent / "build.sh").read_text()
    for path in " ".join(copied).split():
        assert (
            f"!{path}" in allowed or f"!{path}/" in allowed or f"!{path.rstrip('/')}/" in allowed
        ), path
        assert path.rstrip("/") in build_sh, f"build.sh's context lacks {path}"
