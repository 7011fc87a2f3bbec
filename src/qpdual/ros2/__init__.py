"""ROS 2 transport over the embedding API (optional extra ``qpdual[ros2]``).

One module layer, nothing more: the controller node (:mod:`qpdual.ros2.controller_node`)
drives :class:`qpdual.control.controller.DualArmController` and the task's skills exactly as
:class:`qpdual.sim.closed_loop.ClosedLoop` does in process; the sim node
(:mod:`qpdual.ros2.sim_node`) is that same closed loop with the controller reached over
topics. A YARP transport would be one more module beside this one.

The core package never imports this subpackage, and importing this package itself does
not import ``rclpy`` (its modules do, when used): see :mod:`qpdual.ros2.env` for the
loader path that ROS 2's PyPI wheels need before the process starts.
"""
