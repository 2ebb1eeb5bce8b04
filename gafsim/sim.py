"""One running episode of a task: scene construction, the 10 Hz control loop and the success test.

:class:`TaskSim` is shared by the demo recorder (``gafdata sim``), the LeRobot env and the tests, so
that a command executes identically everywhere: the Panda's IK controller gets the 8-d command, then
the physics advances ``PHYSICS_HZ / fps`` steps of 1/240 s.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from gafdata.errors import GafDataError
from gafsim import fixtures as fx
from gafsim.scene import PHYSICS_HZ, BodySpec, Panda, connect, disconnect, load_body, panda_spec
from gafsim.tasks import Task, make_task


def table_spec(urdf_dir: Path) -> BodySpec:
    path = fx.table().write(urdf_dir)
    return BodySpec("table", path.relative_to(urdf_dir.parent).as_posix(), (0.45, 0.0, 0.0))


class TaskSim:
    """A headless PyBullet world running one task episode.

    ``urdf_dir`` receives the fixture URDFs (a temporary folder when None); manifest paths are
    relative to its parent. ``params`` overrides the seeded placement.
    """

    def __init__(
        self,
        task: str | Task,
        seed: int = 0,
        fps: int = 10,
        urdf_dir: Path | None = None,
        params: dict[str, float] | None = None,
    ):
        if PHYSICS_HZ % fps:
            raise GafDataError(f"fps {fps}: must divide the physics rate {PHYSICS_HZ} Hz")
        self.task = make_task(task) if isinstance(task, str) else task
        self.seed = int(seed)
        self.fps = int(fps)
        self.substeps = PHYSICS_HZ // self.fps
        if urdf_dir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="gaf_pb_")
            urdf_dir = Path(self._tmp.name) / "urdf"
        self.urdf_dir = Path(urdf_dir)
        self.base_dir = self.urdf_dir.parent
        self.bc = connect()
        self.params = params if params is not None else self.task.sample(np.random.default_rng(self.seed))
        self.specs: list[BodySpec] = [
            table_spec(self.urdf_dir),
            panda_spec(),
            *self.task.bodies(self.params, self.urdf_dir),
        ]
        self.uids: dict[str, int] = {s.name: load_body(self.bc, s, self.base_dir) for s in self.specs}
        self.panda = Panda(self.bc, self.uids["panda"])
        self.task.params = dict(self.params)
        self.task.setup(self.bc, self.uids)
        self.panda.apply(self.panda.state())
        self.frame = 0

    def state(self) -> np.ndarray:
        """The 8-d EE state (TCP position, xyzw quaternion, gripper opening)."""
        return self.panda.state()

    def step(self, command: np.ndarray) -> None:
        """Execute one 8-d command for one frame (1 / fps seconds)."""
        self.panda.apply(command)
        for _ in range(self.substeps):
            self.bc.stepSimulation()
        self.frame += 1
        self.task.update(self.bc)

    def success(self) -> bool:
        return bool(self.task.success(self.bc))

    def expert_commands(self) -> np.ndarray:
        """The scripted expert's commands ``(N, 8)`` from the current state."""
        return self.task.expert_commands(self.params, self.state(), self.fps)

    def close(self) -> None:
        if self.bc is not None:
            disconnect(self.bc)
            self.bc = None
        if getattr(self, "_tmp", None) is not None:
            self._tmp.cleanup()
            self._tmp = None

    def __enter__(self) -> TaskSim:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
