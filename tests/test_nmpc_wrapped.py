"""The wrapped robustness test's machinery (flexbee_opt.bench.nmpc_wrapped): the late command is exactly the
previous period's, the read noise has the stated spread and keeps the quaternion a rotation, and the verdict
follows the flights."""

import numpy as np

from flexbee_opt.bench.nmpc_wrapped import TARGET, Flight, NoisyAndLate, summarise, target_met
from flexbee_opt.control.base import ControlOutput
from flexbee_opt.rotations import quat_error_angle


class _Echo:
    """Commands that encode the time and the state read, so the wrapper's bookkeeping can be checked."""

    dt = 0.02

    def reset(self, x0, t0=0.0):
        self.resets = getattr(self, "resets", 0) + 1

    def compute(self, t, x, reference):
        return ControlOutput(commands=np.full(12, t), wrench=np.asarray(x[:6], dtype=float), status=f"ok {t:.2f}")


def _hover():
    x = np.zeros(13)
    x[6] = 1.0
    return x


def test_late_command_is_the_previous_periods_and_the_status_is_the_current_solves():
    wrapped = NoisyAndLate(_Echo(), (0.0, 0.0, 0.0, 0.0), late=True, seed=0)
    wrapped.reset(_hover())
    outputs = [wrapped.compute(k * 0.02, _hover(), None) for k in range(4)]
    # the first period holds the first command; then each command acts one period after it was computed
    np.testing.assert_array_equal([o.commands[0] for o in outputs], [0.0, 0.0, 0.02, 0.04])
    assert [o.status for o in outputs] == ["ok 0.00", "ok 0.02", "ok 0.04", "ok 0.06"]
    wrapped.reset(_hover())  # a reset forgets the pending command
    assert wrapped.compute(1.0, _hover(), None).commands[0] == 1.0
    on_time = NoisyAndLate(_Echo(), (0.0, 0.0, 0.0, 0.0), late=False, seed=0)
    assert on_time.compute(0.5, _hover(), None).commands[0] == 0.5


def test_read_noise_has_the_stated_sigma_and_keeps_a_unit_quaternion():
    sigma = (1e-3, 1e-2, np.radians(0.2), 1e-2)
    wrapped = NoisyAndLate(_Echo(), sigma, late=False, seed=3)
    x = _hover()
    reads = np.array([wrapped.read(x) for _ in range(4000)])
    for block, s in ((slice(0, 3), sigma[0]), (slice(3, 6), sigma[1]), (slice(10, 13), sigma[3])):
        np.testing.assert_allclose(np.std(reads[:, block], axis=0), s, rtol=0.06)
        np.testing.assert_allclose(np.mean(reads[:, block], axis=0), 0.0, atol=4 * s / np.sqrt(4000))
    np.testing.assert_allclose(np.linalg.norm(reads[:, 6:10], axis=1), 1.0, atol=1e-12)
    # three independent small angles of sigma s: the rotation angle's RMS is sqrt(3) s
    angle = quat_error_angle(reads[:, 6:10], np.tile(x[6:10], (len(reads), 1)))
    np.testing.assert_allclose(np.sqrt(np.mean(angle ** 2)), np.sqrt(3) * sigma[2], rtol=0.05)


def _flight(controller, fallbacks=0, lost=False, setting=TARGET, seed=0):
    return Flight("circle_fast", controller, setting, seed, 0.01, 1.0, 0.02, fallbacks, lost, 1.0, 1.0)


def test_target_needs_every_nmpc_flight_at_twice_the_noise_kept_and_without_fallback():
    good = [_flight("pid"), _flight("nmpc"), _flight("nmpc", seed=1)]
    assert target_met(summarise(good))
    assert not target_met(summarise(good + [_flight("nmpc", fallbacks=1, seed=2)]))
    assert not target_met(summarise(good + [_flight("nmpc", lost=True, seed=2)]))
    # a PID loss does not decide the NMPC's target, and no NMPC flight at the target setting is not a pass
    assert target_met(summarise(good + [_flight("pid", lost=True, seed=1)]))
    assert not target_met(summarise([_flight("nmpc", setting="true state, on time")]))
