# vi_planner_node parameters: every parameter with its default (see docs/parameters.md).
# Use:  vi_planner_node --ros-args --params-file config/planner.yaml
# Values here are the built-in defaults, so this file changes nothing until you edit it.
/**/vi_planner:  # any namespace
  ros__parameters:
    # mechanical system to plan for; fixed for the node's lifetime (one node per robot); one of bicycle, particle, unicycle (read-only)
    system: "particle"
    # bicycle: mass [kg] (used when system=bicycle); in [1e-06, 1e+06]
    bicycle.m: 1.0
    # bicycle: moment of inertia about the vertical axis [kg m^2] (used when system=bicycle); in [1e-06, 1e+06]
    bicycle.J: 0.1
    # bicycle: moment of inertia of the steering joint [kg m^2] (used when system=bicycle); in [1e-06, 1e+06]
    bicycle.Js: 0.01
    # bicycle: distance rear axle to front axle [m] (used when system=bicycle); in [1e-06, 1e+06]
    bicycle.wheelbase: 0.5
    # unicycle: mass [kg] (used when system=unicycle); in [1e-06, 1e+06]
    unicycle.m: 1.0
    # unicycle: moment of inertia about the vertical axis [kg m^2] (used when system=unicycle); in [1e-06, 1e+06]
    unicycle.J: 0.1
    # plan duration T [s] when the request's stamps do not give one (start.header.stamp or goal.header.stamp zero); in [0.001, 3600]
    horizon: 2.0
    # number of time steps N of the discretisation (changing it rebuilds the planner); in [5, 100000]
    steps: 100
    # largest steps value accepted (bounds the solver's memory and time); in [5, 100000]
    max_steps: 1000
    # frame of every pose in and out; requests in another frame are refused (no TF lookup); non-empty
    frame_id: "map"
    # solver convergence tolerance: the relative stationarity residual and the constraint residual must both fall below it, or below their round-off floor where that is higher (about 1e-11 at 100 steps, growing like steps^2: 6e-8 at 7000; a floor above 1e-6 is no convergence); such a plan's message says so; in [1e-14, 1]
    tolerance: 1.0e-08
    # iteration limit of each solve attempt (each Newton solve, and IPOPT's); a request that needs more fails with status 'max iterations' (its iterations value counts every attempt); in [1, 100000]
    max_iterations: 100
    # solver: 'auto' (Newton on the KKT conditions, IPOPT if that fails), 'newton' or 'ipopt' alone; one of auto, newton, ipopt
    method: "auto"
    # wall-clock limit per solve [s]; a request that needs longer fails with status 'time limit'; in [0.001, 3600]
    time_limit: 5.0
    # start each solve from the previous solution (fast re-planning; a goal or start moved by more than half the start-goal distance is solved cold); false makes every request independent of earlier ones, as `vi-planner replay` solves
    warm_start: true
    # directory for the per-request MCAP run logs (created if missing; '~' expands); if it cannot be written, planning goes on and the status says so; non-empty
    log_dir: "~/.ros/vi_planner/runs"
    # keep at most this many run logs in log_dir, deleting the oldest (0: keep all); in [0, 1e+06]
    log_max_files: 0
    # keep the run logs in log_dir within this many bytes, deleting the oldest (0: no limit); in [0, 1e+15]
    log_max_bytes: 0
    # run logs waiting to be written in the background; when full, requests wait (back-pressure); a SIGKILL loses at most these; in [1, 10000] (read-only)
    log_queue_size: 32
    # nav_msgs/Odometry topic giving the start state when start.header.frame_id is empty; non-empty (read-only)
    odom_topic: "odom"
    # oldest odometry accepted as a start state [s] (age = now - header.stamp); in [0, 3600]
    odom_max_age: 1.0
    # how far ahead of the node's clock an odometry stamp may be [s]; odometry stamped further ahead is refused (clocks that disagree, or use_sim_time set on one side only); in [0, 60]
    odom_future_tolerance: 0.1
