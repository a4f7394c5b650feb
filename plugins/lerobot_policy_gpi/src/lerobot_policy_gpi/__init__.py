"""GPI as a LeRobot policy (`--policy.type=gpi`).

LeRobot (0.4.x) imports every installed distribution whose name begins with
`lerobot_policy_`; importing this package registers the config "gpi". LeRobot
then finds the policy class in `modeling_gpi` (GPIConfig → GPIPolicy) and the
processors in `processor_gpi` (`make_gpi_pre_post_processors`) by name.
"""

from lerobot_policy_gpi.configuration_gpi import GPIConfig

__all__ = ["GPIConfig"]
