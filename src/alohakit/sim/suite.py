"""The task registry: every sim task once, with everything the rest of the package needs to
know about it (dm_control's ``suite`` is the model). Recording, replay, evaluation, the CLI
and the tests read tasks only from here.
"""

from __future__ import annotations

from dataclasses import dataclass

from alohakit.robot import MAX_REWARD
from alohakit.sim.tasks import Insertion, Task, TransferCube
from alohakit.sim.waypoints import WaypointPlan, insertion_waypoints, transfer_cube_waypoints

#: "joint": 14-d absolute joint targets (recorded and evaluated); "mocap": end-effector
#: targets (the scripted demonstrations).
CONTROLS = ("joint", "mocap")


@dataclass(frozen=True)
class TaskInfo:
    """One sim task.

    Attributes:
        task_class: objects, randomization and reward stages (``alohakit.sim.tasks``).
        milestones: the stage columns the paper reports for the task (Table 1), each as
            (column name, lowest reward stage that counts for it); the last is success.
        episode_len: steps per episode in the paper's scripted datasets.
        waypoints: the scripted policy's plan (``alohakit.sim.waypoints``).
        model_files: control ("joint" | "mocap") -> MJCF file in gym-aloha's assets.
    """

    task_class: type[Task]
    milestones: tuple[tuple[str, int], ...]
    episode_len: int
    waypoints: WaypointPlan
    model_files: dict[str, str]

    @property
    def name(self) -> str:
        """The task's name on the command line and in episode attributes."""
        return self.task_class.name

    def __post_init__(self) -> None:
        if set(self.model_files) != set(CONTROLS):
            raise ValueError(f"task {self.name}: model_files needs one file per control {CONTROLS}")
        if self.milestones[-1][1] != MAX_REWARD:
            raise ValueError(f"task {self.name}: the last milestone must be stage {MAX_REWARD} (success)")


# Milestones (paper Table 1): Transfer Cube 1 right gripper touches the cube, 2 lifted,
# 4 handed over; Insertion 2 both objects grasped and lifted, 3 peg touches socket, 4 peg
# touches the pin. Both tasks run 400 steps (8 s) in the scripted datasets (Section 5).
SUITE: dict[str, TaskInfo] = {
    info.name: info
    for info in (
        TaskInfo(TransferCube, (("Touched", 1), ("Lifted", 2), ("Transfer", 4)), 400,
                 transfer_cube_waypoints,
                 {"joint": "bimanual_viperx_transfer_cube.xml",
                  "mocap": "bimanual_viperx_end_effector_transfer_cube.xml"}),
        TaskInfo(Insertion, (("Grasp", 2), ("Contact", 3), ("Insert", 4)), 400,
                 insertion_waypoints,
                 {"joint": "bimanual_viperx_insertion.xml",
                  "mocap": "bimanual_viperx_end_effector_insertion.xml"}),
    )
}
TASK_NAMES = tuple(SUITE)


def task_info(name: str) -> TaskInfo:
    """The registry entry of ``name``; ValueError listing the valid names otherwise."""
    try:
        return SUITE[name]
    except KeyError:
        raise ValueError(f"unknown sim task {name!r}; valid tasks: {', '.join(TASK_NAMES)}") from None
