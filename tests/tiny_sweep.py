"""The test sweep: the smallest sweep that still ends at least one training episode per model.

3 configurations of one group (eps_delta and beta with full sensing, none with the joints alone, on one padded
observation) x 2 seeds, one env per model, a 3-step refine stage and 3 test cases, one of each object type. Shared by
tests/test_sweep.py, tests/test_sharding.py and tests/test_warp.py; conftest's ``tiny_sweep_run`` runs it once per
test session.
"""

CONFIGS = ("eps_delta", "beta", "none")
GROUP = "eps_delta+beta+none"
REWARD = {"eps_delta": "eps_delta", "beta": "beta", "none": "eps_delta"}
SENSING = {"eps_delta": "full", "beta": "full", "none": "none"}
SEEDS = 2
TEST_CASES = 3
CHUNK = 8
STEPS = 8

# The smoke preset made smaller still: one env per model, an 8-step budget, a 3-step refine stage and a 2-step lift
# and hold, and physics at 1/120 s (a quarter of the paper's rate), stepped by MuJoCo C (``sim.impl=c``): the
# training and test programs then hold no traced physics, which cuts their compile from about 300 s to 80 s on two
# cores. MuJoCo C is also the sweep's CPU physics profile; the env's step under MJX-JAX (the SimConfig default) is
# checked against C episode by episode in tests/test_env.py; tests/test_warp.py runs this sweep under MuJoCo Warp.
ARGS = [
    "--preset", "smoke", "--configs", ",".join(CONFIGS), "--seeds", str(SEEDS), "--steps", str(STEPS),
    "--envs-per-model", "1", "--test-cases", str(TEST_CASES),
    "--set", "sim.impl=c", "--set", "sim.timestep=1/120", "--set", "env.refine_steps=3", "--set", "env.lift_steps=2",
    "--set", "env.hold_steps=2", "--set", f"sac.checkpoint_every_iters={CHUNK}", "--set", "sac.max_iterations=64",
    "--set", "sac.learning_starts=4", "--set", "sac.batch_size=8", "--no-render",
]
