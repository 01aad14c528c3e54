"""Both steps on the paper's line with the Python API, on a MuJoCo plant with model–plant mismatch.

Step 1 learns from the kinematic limits alone; step 2 runs the trajectory on the
simulated arm, marks the states where the measured torques exceed the limits and
relearns until a run is clean.

    python examples/topto6_line.py
"""

from topto import PlanConfig, plan


def report(record):
    print(f"run {record['k']}: T = {record['T']:.4f} s, {record['violations']} samples over a limit, "
          f"max |tau|/limit = {max(record['max_torque_ratio']):.3f}")


result = plan(PlanConfig(robot="topto6", path="line", plant="mujoco", mismatch="default",
                         learner="topto-sarsa", out="runs/example-line"), on_interaction=report)
s1, final = result.summary["step1"], result.summary["final"]
print(f"step 1: T = {s1['T']:.4f} s after {s1['episodes']} episodes ({s1['learn_s']:.2f} s)")
print(f"final:  T = {final['T']:.4f} s after {final['interactions']} runs ({final['status']})")
print("run directory:", result.run_dir)
