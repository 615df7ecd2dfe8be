# The robot graph (issue 12): a unicycle parked at a goal pose by the Brockett law, through
# a delay tau = 0.05 s on its odometry. Sim mode: a lockstep on the messages, equal to
# core.unicycle.simulate_parking_sampled to 1e-12. The initial pose is inside the parking
# basin |x3| < (alpha/2)(x1^2 + x2^2) (x = core.unicycle.to_brockett(pose, goal_pose)).
#   ros2 run delaystab_ros topic_relay --ros-args --params-file config/robot.yaml
#   ros2 run delaystab_ros parking_controller --ros-args --params-file config/robot.yaml \
#       -r odom:=odom_delayed
#   ros2 run delaystab_ros plant --ros-args --params-file config/robot.yaml
# On a real base (or a simulator that speaks cmd_vel and odom): start only the relay and
# the controller, with mode: wall on the relay.
plant:
  ros__parameters:
    system: unicycle
    mode: sim
    step: 0.01
    duration: 20.0
    initial_pose: [1.03, 0.33, 1.1]
topic_relay:
  ros__parameters:
    input_topic: odom
    output_topic: odom_delayed
    type: nav_msgs/msg/Odometry
    mode: sim
    delay: 0.05
parking_controller:
  ros__parameters:
    alpha: 1.0
    order: consistent
    goal_pose: [0.5, -0.3, 0.5]
    position_tolerance: 0.01
    heading_tolerance: 0.0349066
