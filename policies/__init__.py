"""Policies: one batched protocol for everything that drives pedestrians (see `policies.base`)."""

from policies.base import ForceModelPolicy, Policy, SocialForcePolicy

__all__ = ["ForceModelPolicy", "Policy", "SocialForcePolicy"]
