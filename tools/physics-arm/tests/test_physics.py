"""The generator's physics: a normal cycle tracks its plan, every anomaly changes what the
joint torque sensors measure through the engine's dynamics, and one robot is reproducible.

    PYTHONPATH=tools/physics-arm python3 -m unittest discover tools/physics-arm/tests
"""

import unittest

import numpy as np

from physics_arm import build, faults, program, sim

#: The measured torque (N m, any axis) a fault must move at some instant, against the same
#: cycle run normally.
VISIBLE = {c: 0.1 for c in faults.CATEGORIES}


class Physics(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        rng = np.random.default_rng(11)
        cls.robot = sim.Robot(build.draw("ur5", rng, sensor_noise=0.05, stribeck=0.5,
                                         station_stiffness=3e5))
        cls.program = program.Program.variant(rng, 0.05)
        cls.cycle = program.plan(cls.program, np.random.default_rng(5), sim.DT,
                                 spot_jitter=0.02, tempo_jitter=0.03)
        cls.normal = cls.simulate(faults.Fault(faults.NORMAL))

    @classmethod
    def simulate(cls, fault):
        return cls.robot.run(cls.cycle, fault, warmth=1.0, rate=100.0,
                             rng=np.random.default_rng(0))

    def test_a_normal_cycle_tracks_its_plan_and_holds_the_arm_up(self):
        rec = self.normal
        self.assertLess(np.abs(rec.q - rec.target_q).max(), 0.01)
        shoulder = np.abs(rec.joint_torque[:, 1]).mean()
        wrist = np.abs(rec.joint_torque[:, 5]).mean()
        self.assertGreater(shoulder, 10.0)
        self.assertGreater(shoulder, 10 * wrist)
        # The drive's feed-forward knows most of the dynamics: the PD loop adds little.
        share = np.abs(rec.commanded - rec.target_torque).mean() / np.abs(rec.commanded).mean()
        self.assertLess(share, 0.3)

    def test_every_anomaly_moves_the_measured_torques_through_the_dynamics(self):
        for category in faults.CATEGORIES:
            with self.subTest(faults.CATEGORIES[category]):
                rng = np.random.default_rng(category)
                fault = faults.draw(category, rng, self.cycle)
                if fault.joint is not None:
                    fault.joint = 1  # the loaded shoulder: visible whatever the draw
                rec = self.simulate(fault)
                moved = np.abs(rec.joint_torque - self.normal.joint_torque).max()
                self.assertGreater(moved, VISIBLE[category], fault)
                # Nothing a fault does is unphysical: the arm stays within its torque limits.
                self.assertLess(np.abs(rec.commanded).max(), 400.0, fault)

    def test_a_lost_can_unloads_the_shoulder_while_carrying(self):
        start, end = self.cycle.phase_window(program.HOLDING)
        lost = self.simulate(faults.Fault(5))
        window = slice(start // 10 + 20, end // 10 - 20)
        held = np.abs(self.normal.joint_torque[window, 1]).mean()
        empty = np.abs(lost.joint_torque[window, 1]).mean()
        # About the can's weight times its lever, a few N m.
        self.assertGreater(held - empty, 0.5)

    def test_sensors_report_offset_noise_and_steps(self):
        sensor = self.robot.build.sensors_a[1]
        true = self.normal.joint_torque[:, 1]
        measured = sim.measure(true, sensor, offset=0.4, rng=np.random.default_rng(1))
        steps = measured / sensor.step
        self.assertTrue(np.allclose(steps, np.round(steps)))
        self.assertAlmostEqual(float(np.median(measured - sensor.gain * true)), 0.4, delta=0.1)
        again = sim.measure(true, sensor, offset=0.4, rng=np.random.default_rng(1))
        self.assertTrue(np.array_equal(measured, again))


if __name__ == "__main__":
    unittest.main()


class Arguments(unittest.TestCase):
    """What the command refuses before it simulates anything."""

    def test_negative_or_empty_counts_and_no_workers_are_refused_with_a_message(self):
        import contextlib
        import io
        import tempfile
        from pathlib import Path

        from physics_arm import generate

        with tempfile.TemporaryDirectory() as tmp:
            out = str(Path(tmp) / "x.parquet")
            for bad, says in [
                (["--train", "-1"], "negative"),
                (["--per-category", "-3"], "negative"),
                (["--train", "0", "--test-normals", "0", "--per-category", "0"], "nothing"),
                (["--jobs", "0"], "--jobs"),
            ]:
                err = io.StringIO()
                with self.assertRaises(SystemExit) as exit, contextlib.redirect_stderr(err):
                    generate.main(["--out", out, *bad])
                self.assertEqual(exit.exception.code, 2, bad)
                self.assertIn(says, err.getvalue(), bad)
            self.assertFalse(list(Path(tmp).iterdir()), "nothing written")
