"""Names that modules without jax share with the simulation (``stats``, ``plots``, ``report`` import no jax)."""

#: Why an episode ended (``EnvState.end_reason`` holds the index): "unfinished" (not ended yet, or stopped by the
#: period cap), "held" (hold success), "dropped_in_hold", "dropped_in_lift" (not lifted off its support when the lift
#: ended), "moved_in_refine" (the object moved more than env.obj_shift_tol while refining), "joint_limit" (a proximal
#: joint reached env.joint_limit while refining), "invalid" (knocked over on every retry), "nonfinite" (non-finite
#: physics state) and "overflow" (MuJoCo Warp's buffers overflowed). The last three are not scored.
#: Test sets named instead of a file (the sweep's ``--cases``): the authors' 240 cases (package data) or the
#: project's generated set (``cases.load_test_set``).
CASE_SETS: tuple[str, ...] = ("authors", "generated")

#: Names of the per-sample reward terms (``rewards.reward_terms``; ``EnvState.reward_terms`` holds them in this order):
#: the grasp metrics, the two reward components and the reward.
TERM_NAMES: tuple[str, ...] = ("epsilon_f", "epsilon_tau", "delta_cur", "delta_task", "eps", "delta", "reward")

END_REASONS: tuple[str, ...] = ("unfinished", "held", "dropped_in_hold", "dropped_in_lift", "moved_in_refine",
                                "joint_limit", "invalid", "nonfinite", "overflow")
