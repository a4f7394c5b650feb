"""Bimanual ALOHA in simulation (gym-aloha 0.1.5, MuJoCo 3.8 through dm_control): the env
without the renders a state policy does not need, the seed rule, and the scripted
end-effector experts that make the demonstrations. Lives in its own environment
(`make aloha-env`), see pyproject's `aloha` extra."""
