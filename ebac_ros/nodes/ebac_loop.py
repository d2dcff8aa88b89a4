"""
The loop in one process: nodes ``/joint_sim`` and ``/ebac_controller`` on one executor.

As ros2_control runs the hardware interface and its controllers in one process on one loop
thread, this process runs the simulated joint and the controller as the same two nodes (same
names, published topics, parameters and services: ``ros2 param set /ebac_controller k_pf 80.0``
works unchanged). Each joint state is handed to the controller by a call on joint_sim's loop
thread and its command comes back in the same call (:func:`link`), as a ros2_control controller
reads its state interfaces; both are still published (a recorder, the monitor or ``ros2 topic
echo`` see them), but neither node subscribes to the other. The monitor and the recorder stay
in their own processes.

Parameters come as for the separate nodes: ``--params-file`` blocks per node name (a preset
file has one for each); a ``-p`` override applies to every node that declares the name.
"""

import sys
from typing import List, Optional, Tuple

from ebac_ros.nodes.ebac_controller import EbacController
from ebac_ros.nodes.entry import run_node
from ebac_ros.nodes.executor import make_executor
from ebac_ros.nodes.joint_sim import JointSim

NAME = 'ebac_loop'


def build() -> Tuple[JointSim, EbacController]:
    """Return the two nodes, linked: samples and commands go between them by calls."""
    controller = EbacController()
    sim = JointSim()
    link(sim, controller)
    return sim, controller


def link(sim: JointSim, controller: EbacController) -> None:
    """Hand each joint state to the controller and its command back by calls, on one thread."""
    controller.send_commands_to(sim.take_commands_directly())
    sim.send_samples_to(controller.take_samples_directly())


def run(nodes: Tuple[JointSim, EbacController]) -> None:
    """Run joint_sim's loop with the controller on the same executor."""
    sim, controller = nodes
    executor = make_executor(sim.context)
    try:
        # inside: a signal may shut the context down between the two lines, and an executor
        # left without shutdown() aborts the process at exit (its C++ thread still joinable)
        executor.add_node(controller)
        sim.run(executor)
    finally:
        if controller in executor.get_nodes():
            executor.remove_node(controller)
        executor.shutdown()


def main(args: Optional[List[str]] = None) -> int:
    """Run the composed loop; exit code 0 at the end of the run or on a signal."""
    return run_node(NAME, build, run, args)


if __name__ == '__main__':
    sys.exit(main())
