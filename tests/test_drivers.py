"""The driver protocol (`nsp_env.env.driver`) and its one registry of names (`make_driver`)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nsp_env.crowd_models import make_crowd_model
from nsp_env.env import CrowdConfig
from nsp_env.env.driver import (
    ForceModel,
    Policy,
    SupportsAlpha,
    SupportsWarmStart,
    check_driver_name,
    force_model_source,
    make_driver,
    register_driver,
)
from nsp_env.env.registration import CrowdNavEnv
from nsp_env.errors import ConfigError
from nsp_env.scenes import load_scene
from policies import (
    ConstantVelocityPolicy,
    MixedPolicy,
    ORCAPolicy,
    PredictorPolicy,
    SocialForcePolicy,
)

SMALL = {"scene": "corridor", "n_background": 6, "max_steps": 30}


@pytest.fixture(scope="module")
def plaza():
    return load_scene("plaza"), CrowdConfig(n_agents=4)


def test_optional_abilities_are_protocols() -> None:
    social, still = SocialForcePolicy(), ConstantVelocityPolicy()
    mixed = MixedPolicy([(range(2), social)], default=still)
    assert all(isinstance(p, Policy) for p in (social, still, mixed))
    assert isinstance(social, ForceModel) and not isinstance(still, ForceModel)
    assert force_model_source(social) is social.parameter_source
    assert force_model_source(still) is None and force_model_source(None) is None
    assert isinstance(mixed, SupportsAlpha) and isinstance(mixed, SupportsWarmStart)
    assert not isinstance(still, SupportsAlpha) and not isinstance(still, SupportsWarmStart)
    assert not isinstance(object(), Policy)


@pytest.mark.parametrize("name", ["sf25", "sf50"])
def test_force_model_names_give_the_crowd_model_of_make_crowd_model(plaza, name: str) -> None:
    scene, config = plaza
    driver = make_driver(name, scene, config)
    source, force = make_crowd_model(name, scene, config)
    assert driver.background_policy is None
    assert driver.crowd_model == source and driver.force_config == force


@pytest.mark.parametrize(
    ("name", "kind"),
    [
        ("cv", ConstantVelocityPolicy),
        ("orca", ORCAPolicy),
        ("lstm", PredictorPolicy),
        ("policies:constant_velocity_predictor", PredictorPolicy),
    ],
)
def test_policy_names_give_a_background_policy(plaza, name: str, kind: type) -> None:
    driver = make_driver(name, *plaza)
    assert type(driver.background_policy) is kind and driver.crowd_model is None
    assert driver.simulator_kwargs()["background_policy"] is driver.background_policy


@pytest.mark.parametrize("name", ["bogus", "cv:extra", "sf25:extra", "", ":x"])
def test_unknown_names_are_refused_with_the_choices(plaza, name: str) -> None:
    with pytest.raises(ConfigError, match=r"unknown crowd model or policy .*orca.*module:callable"):
        make_driver(name, *plaza)
    with pytest.raises(ConfigError, match="unknown crowd model or policy"):
        check_driver_name(name)


def test_an_unimportable_module_callable_is_named(plaza) -> None:
    with pytest.raises(ValueError, match="cannot import 'no_such_module_x'"):
        check_driver_name("no_such_module_x:f")
    with pytest.raises(TypeError, match="a driver name is a string"):
        make_driver(3, *plaza)


def rollout(env: CrowdNavEnv, steps: int = 4) -> torch.Tensor:
    env.reset(seed=3)
    for _ in range(steps):
        env.step(np.zeros(2, np.float32))
    return env.sim.state.position.clone()


def test_crowdnav_by_name_equals_crowdnav_by_object() -> None:
    """The registry is the envs' resolver: "cv" drives the background as the object does."""
    by_name = rollout(CrowdNavEnv(**SMALL, background_policy="cv"))
    by_object = rollout(CrowdNavEnv(**SMALL, background_policy=ConstantVelocityPolicy()))
    torch.testing.assert_close(by_name, by_object, rtol=0, atol=0)


def test_registered_names_reach_the_envs() -> None:
    calls = []

    def still(name, scene, config):
        calls.append(name)
        return make_driver("cv", scene, config)

    register_driver("still_for_test", still)
    try:
        env = CrowdNavEnv(**SMALL, background_policy="still_for_test")
        torch.testing.assert_close(
            rollout(env), rollout(CrowdNavEnv(**SMALL, background_policy="cv")), rtol=0, atol=0
        )
        assert calls == ["still_for_test"]
    finally:
        from nsp_env.env import driver

        driver._REGISTRY.pop("still_for_test")
    with pytest.raises(ConfigError, match="without ':'"):
        register_driver("a:b", still)
