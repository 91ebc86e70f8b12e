"""The paper's four contact-rich tasks and their variants, registered by id (see :mod:`.base`)."""

# Importing a task module registers its conditions.
from lerobot_ccvla_sim.tasks import insert_plug, open_window, push_button, wipe_board  # noqa: F401
from lerobot_ccvla_sim.tasks.base import (  # noqa: F401
    PHYSICS_VARIATIONS,
    Task,
    TaskInfo,
    TaskReset,
    available_tasks,
    canonical_task_id,
    make_task,
    register_task,
)
