"""Shared objects across threads and processes (issue 11, row 1; docs/reliability.md).

Allocators serialise their calls with a per-object lock, so N threads sharing one get exactly the
answers of sequential calls; controllers carry state and refuse a second thread clearly; both are
rebuilt from their constructor arguments when pickled (what process-pool workers need).
"""

import pickle
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from flexbee_opt import FlexbeeParams
from flexbee_opt.allocation import make_allocator
from flexbee_opt.control import (
    CascadedPid,
    ConcurrentUseError,
    LockedNozzleController,
    Reference,
    grasp_shape,
)

PARAMS = FlexbeeParams()
MG = PARAMS.mass * PARAMS.gravity
THREADS = 4
TOLERANCE = 1e-9  # N: "the answers of sequential calls"
#: DAQP warm-starts from the previous working set, so its answer depends on the call order by
#: round-off: the same 8000 demands called sequentially in a shuffled order differ by up to
#: 1.7e-9 N (1 demand of 8000, an unattainable one; 44 above 1e-10 N). Threads change the order.
ORDER_TOLERANCE = 1e-8


def demands(count: int, seed: int) -> np.ndarray:
    """Wrenches around hover, a good share of them beyond the limits (the QP solver then works)."""
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-12, 12, (count, 2)), rng.uniform(0, 32, count),
                            rng.uniform(-0.6, 0.6, (count, 3))])


def answers(allocator, chunk, field: str) -> np.ndarray:
    return np.array([getattr(allocator.allocate(w), field).reshape(-1) for w in chunk])


def shared_vs_sequential(allocator, per_thread: int, field: str = "forces") -> float:
    """Largest difference between THREADS threads sharing ``allocator`` and sequential calls, in
    the results' ``field`` (forces [N] or wrench_achieved [N, N m])."""
    work = [demands(per_thread, seed) for seed in range(THREADS)]
    sequential = [answers(allocator, chunk, field) for chunk in work]
    barrier = threading.Barrier(THREADS)

    def run(chunk):
        barrier.wait()  # all threads start together: the calls really overlap
        return answers(allocator, chunk, field)

    with ThreadPoolExecutor(THREADS) as pool:
        shared = list(pool.map(run, work))
    return max(float(np.abs(a - b).max()) for a, b in zip(shared, sequential))


def test_qp_shared_by_four_threads_gives_sequential_answers():
    """4 threads x 2000 calls on one DAQP-backed qp allocator (observed before: 1713 answers off by
    up to 7.9 N, then a double free)."""
    allocator = make_allocator("qp", PARAMS)
    assert shared_vs_sequential(allocator, 2000) <= ORDER_TOLERANCE


def test_qp_qrqp_backend_shared_by_threads():
    """Another back-end (CasADi's qrqp, an exact active-set method) behind the same lock. OSQP is left
    out: its ADMM answer (and whether it stops at its iteration limit) depends on the warm start,
    i.e. on the call order, so it is not "the answer of sequential calls" to 1e-9 N."""
    allocator = make_allocator("qp", PARAMS, backend="qrqp")
    assert shared_vs_sequential(allocator, 100) <= ORDER_TOLERANCE


def test_exact_shared_by_four_threads_gives_sequential_answers():
    """4 threads x 250 calls on one CasADi/IPOPT exact allocator (observed before: segmentation fault).

    250 rather than 2000 per thread: an exact call takes about 4 ms, and 4 x 2000 calls twice
    (shared, then sequential) would take over a minute; 1000 overlapping calls crashed the unlocked
    allocator within the first few. Compared on the achieved wrench: IPOPT starts from the qp answer,
    which depends on the call order by round-off (ORDER_TOLERANCE), and on a flat optimum of the
    nonconvex NLP that moved the forces by up to 3e-5 N in one run while the wrench agreed."""
    allocator = make_allocator("exact", PARAMS)
    assert shared_vs_sequential(allocator, 250, "wrench_achieved") <= ORDER_TOLERANCE


@pytest.mark.parametrize("name, options", [("pinv", {}), ("pinv", {"saturate": "clip"}), ("qp", {"dt": 0.01}),
                                           ("qp", {"backend": "qrqp"}), ("exact", {})])
def test_allocator_pickles_by_construction(name, options):
    allocator = make_allocator(name, PARAMS.with_(thrust_min=0.5), **options)
    rebuilt = pickle.loads(pickle.dumps(allocator))
    assert type(rebuilt) is type(allocator) and rebuilt is not allocator
    assert rebuilt.params == allocator.params
    for w in demands(20, 7):
        assert np.abs(rebuilt.allocate(w).forces_flat - allocator.allocate(w).forces_flat).max() <= TOLERANCE


def test_controller_pickles_by_construction():
    hover = np.zeros(13)
    hover[6] = 1.0
    hover[2] = 1.0
    reference = Reference(position=np.array([0.3, -0.2, 1.2]))
    for controller in (CascadedPid(PARAMS, "qp", dt=0.01),
                       LockedNozzleController(PARAMS, grasp_shape(PARAMS, 0.5, skew=0.17), dt=0.02)):
        rebuilt = pickle.loads(pickle.dumps(controller))
        assert type(rebuilt) is type(controller) and rebuilt.dt == controller.dt
        controller.reset(hover)
        rebuilt.reset(hover)
        for k in range(5):  # same state in, same commands out, step after step
            t = k * controller.dt
            a = controller.compute(t, hover, reference).commands
            b = rebuilt.compute(t, hover, reference).commands
            assert np.abs(a - b).max() <= 1e-12


def test_controller_refuses_a_second_thread():
    controller = CascadedPid(PARAMS, "pinv", dt=0.01)
    x = np.zeros(13)
    x[6] = 1.0
    controller.reset(x)
    inside, release = threading.Event(), threading.Event()
    allocate = controller.allocator.allocate

    def slow_allocate(*args, **kwargs):  # hold the first thread inside compute()
        inside.set()
        release.wait(10)
        return allocate(*args, **kwargs)

    controller.allocator.allocate = slow_allocate
    first = threading.Thread(target=controller.compute, args=(0.0, x, Reference(position=np.zeros(3))))
    first.start()
    try:
        assert inside.wait(10)
        with pytest.raises(ConcurrentUseError, match="one controller per thread"):
            controller.compute(0.0, x, Reference(position=np.zeros(3)))
        with pytest.raises(ConcurrentUseError):
            controller.reset(x)
    finally:
        release.set()
        first.join()
    controller.allocator.allocate = allocate
    # once the first thread has left, another thread may use it (handing over is not sharing)
    assert np.isfinite(controller.compute(0.01, x, Reference(position=np.zeros(3))).commands).all()


def _allocate_in_worker(allocator, wrenches):
    return np.array([allocator.allocate(w).forces_flat for w in wrenches])


def test_allocator_is_rebuilt_in_a_spawned_worker_process():
    """What campaign workers do: the allocator travels by pickle into a fresh interpreter."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    allocator = make_allocator("qp", PARAMS.with_(thrust_min=0.3), dt=0.02)
    wrenches = demands(30, 11)
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        remote = pool.submit(_allocate_in_worker, allocator, wrenches).result(timeout=120)
    local = _allocate_in_worker(make_allocator("qp", PARAMS.with_(thrust_min=0.3), dt=0.02), wrenches)
    assert np.abs(remote - local).max() <= TOLERANCE
