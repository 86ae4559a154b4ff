"""The Metaworld domain: simulated tasks (``envs``), collected datasets (``collection``), scripted
experts (``experts``) and the built-in policy zoo (``zoo``). Importing this package loads no MuJoCo."""

OBSERVATION_DIM, ACTION_DIM = 39, 4  # Metaworld v3's state vector and end-effector action
