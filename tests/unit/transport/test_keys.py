import pytest

from dclpp_dist.transport.keys import KeyFormatError, Keys, matches


def test_every_key_is_under_the_run_prefix():
    k = Keys("run-1_a")
    assert k.transitions(3) == "dclpp/run-1_a/transitions/3"
    assert k.transitions_all() == "dclpp/run-1_a/transitions/*"
    assert k.weights() == "dclpp/run-1_a/weights"
    assert k.weights_latest() == "dclpp/run-1_a/weights/latest"
    assert k.control() == "dclpp/run-1_a/control"
    assert k.status("learner", 0) == "dclpp/run-1_a/status/learner/0"
    assert k.status("actor", 12) == "dclpp/run-1_a/status/actor/12"
    assert k.status_all() == "dclpp/run-1_a/status/**"
    assert k.alive("actor", 2) == "dclpp/run-1_a/alive/actor/2"
    assert k.alive_all() == "dclpp/run-1_a/alive/**"


@pytest.mark.parametrize("run_id", ["", "a/b", "a*", "a b", "r$", "é", "a**", "x/"])
def test_bad_run_ids_are_refused(run_id):
    with pytest.raises(KeyFormatError):
        Keys(run_id)


@pytest.mark.parametrize(
    "role,ident", [("critic", 0), ("learner", 1), ("actor", -1), ("actor", True), ("actor", 1.0)]
)
def test_bad_roles_and_ids_are_refused(role, ident):
    with pytest.raises(KeyFormatError):
        Keys("r").status(role, ident)


def test_parsers_round_trip():
    k = Keys("r")
    assert k.parse_transitions(k.transitions(7)) == 7
    assert k.parse_status(k.status("actor", 4)) == ("actor", 4)
    assert k.parse_status(k.status("learner", 0)) == ("learner", 0)
    assert k.parse_alive(k.alive("actor", 0)) == ("actor", 0)


@pytest.mark.parametrize(
    "key",
    [
        "dclpp/r/transitions/",
        "dclpp/r/transitions/x",
        "dclpp/r/transitions/07",
        "dclpp/r/transitions/-1",
        "dclpp/r/transitions/1/2",
        "dclpp/other/transitions/1",
        "dclpp/r/weights",
        "dclpp/r/transitions/+1",
        "dclpp/r/transitions/١",
    ],
)
def test_malformed_transition_keys_are_refused(key):
    with pytest.raises(KeyFormatError):
        Keys("r").parse_transitions(key)


@pytest.mark.parametrize(
    "key",
    [
        "dclpp/r/status/actor",
        "dclpp/r/status/critic/1",
        "dclpp/r/status/learner/1",
        "dclpp/r/status/actor/1/x",
        "dclpp/r/alive/actor/1",
        "dclpp/r/status//1",
    ],
)
def test_malformed_status_keys_are_refused(key):
    with pytest.raises(KeyFormatError):
        Keys("r").parse_status(key)


def test_an_actors_liveliness_key_carries_its_holder():
    k = Keys("r")
    key = k.alive("actor", 5, "0a1b")
    assert key == "dclpp/r/alive/actor/5/0a1b"
    assert k.parse_alive_holder(key) == ("actor", 5, "0a1b")
    assert k.parse_alive(key) == ("actor", 5)
    assert k.parse_alive_holder(k.alive("learner", 0)) == ("learner", 0, "")
    assert matches(k.alive_all(), key)


@pytest.mark.parametrize(
    "key",
    [
        "dclpp/r/alive/actor/5/",
        "dclpp/r/alive/actor/5/A",
        "dclpp/r/alive/actor/5/*",
        "dclpp/r/alive/actor/5/" + "a" * 33,
        "dclpp/r/alive/actor/05/ab",
        "dclpp/r/alive/learner/1/ab",
        "dclpp/r/alive/actor/5/ab/c",
        "dclpp/r/status/actor/5/ab",
    ],
)
def test_malformed_liveliness_keys_are_refused(key):
    with pytest.raises(KeyFormatError):
        Keys("r").parse_alive_holder(key)


@pytest.mark.parametrize("holder", ["A", "a/b", "*", "a" * 33, "é"])
def test_a_bad_holder_is_refused_when_building(holder):
    with pytest.raises(KeyFormatError):
        Keys("r").alive("actor", 1, holder)


def test_wildcard_matching_follows_zenoh():
    k = Keys("r")
    assert matches(k.transitions_all(), k.transitions(3))
    assert not matches(k.transitions_all(), "dclpp/r/transitions/3/x")
    assert not matches(k.transitions_all(), "dclpp/r/transitions")
    assert matches(k.status_all(), k.status("actor", 1))
    assert matches(k.status_all(), "dclpp/r/status")
    assert not matches(k.status_all(), k.alive("actor", 1))
    assert matches(k.weights(), k.weights()) and not matches(k.weights(), k.weights_latest())
    assert matches("a/**/c", "a/c") and matches("a/**/c", "a/b/x/c")
    assert not matches("a/**/c", "a/b")


def test_the_learner_token_carries_its_epoch():
    from dclpp_dist.transport.keys import KeyFormatError, Keys, matches

    k = Keys("r1")
    key = k.learner_alive(1_765_000_000_000)
    assert key == "dclpp/r1/alive/learner/0/1765000000000"
    assert k.parse_learner_epoch(key) == 1_765_000_000_000
    assert k.parse_learner_epoch(k.alive("learner", 0)) is None  # an older build's token
    assert matches(k.learner_alive_all(), key) and matches(
        k.learner_alive_all(), k.alive("learner", 0)
    )
    assert not matches(k.learner_alive_all(), k.alive("actor", 3))
    for bad in (
        "dclpp/r1/alive/learner/0/07",
        "dclpp/r1/alive/learner/0/x",
        "dclpp/r2/alive/learner/0/5",
    ):
        try:
            k.parse_learner_epoch(bad)
        except KeyFormatError:
            continue
        raise AssertionError(bad)
    for bad_epoch in (-1, True, 2**63):
        try:
            k.learner_alive(bad_epoch)
        except KeyFormatError:
            continue
        raise AssertionError(bad_epoch)
