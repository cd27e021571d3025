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
    # solver convergence tolerance: the relative stationarity residual and the constraint residual must both fall below it, or below their round-off floor where that is higher (about 1e-11 at 100 steps, growing like steps^2: 6e-8 at 7000; a floor above 1e-6 is no convergence); such a plan's message says so; a plan counts as solved when it breaks its constraints by no more than the tolerance; in [1e-14, 0.001]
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
    # nav_msgs/Odometry topic giving the start state when start.header.frame_id is empty; a name that is not a valid topic stops the node at start-up; non-empty (read-only)
    odom_topic: "odom"
    # oldest odometry accepted as a start state [s] (age = now - header.stamp); in [0, 3600]
    odom_max_age: 1.0
    # nav_msgs/OccupancyGrid topic of the map to plan in (any reliability and durability: map_server's latched map, SLAM nodes' volatile or best-effort maps); '' for none; a name that is not a valid topic stops the node at start-up. A map in a frame other than frame_id is refused (read-only)
    map_topic: "map"
    # map_server YAML file loaded at start-up ('' for none); a map on map_topic replaces it (read-only)
    map_yaml: ""
    # a request before any map has arrived (map_topic set, no map_yaml): 'plan_free' plans without obstacles and says so in the status message, 'refuse' refuses it with the reason; one of plan_free, refuse
    before_map: "plan_free"
    # unknown map cells (-1, and the map's outside) are obstacles (read-only)
    unknown_is_obstacle: true
    # cells with occupancy >= this are obstacles (map_server's 0.65); for a Nav2 costmap topic (costs scaled to 0..100) the lethal-cost threshold: 100 lethal, 99 inscribed; in [1, 100] (read-only)
    occupied_threshold: 65
    # the robot in the map: [r] (a disc of radius r [m] around the pose) or circles [x1, y1, r1, x2, y2, r2, ...] in the body frame (x forward; the bicycle's pose is its rear axle), at most 4 circles; 1 or 3k numbers, r >= 0, k <= 4
    footprint: [0.2]
    # extra distance [m] the plan keeps from obstacles beyond the footprint (the seed search and the solver); a start or goal closer than this is refused; in [0, 10]
    clearance: 0.05
    # in a map, when the stamps give no horizon: 'path' takes T = seed path length / cruise_speed (a car's: the longer of the grid path and its drivable path), 'fixed' the horizon parameter; one of fixed, path
    horizon_mode: "path"
    # mean speed [m/s] of horizon_mode 'path' (rest to rest, the peak is about 1.5 times it: keep it below 2/3 of a speed bound); in [0.001, 100]
    cruise_speed: 0.3
    # bound [lo, hi] on x, in a map and without one (-.inf/.inf: that side unbounded), for the systems that have it; changes take effect at the next request; [lo, hi], lo < hi, finite sides within 1e150
    bounds.x: [-.inf, .inf]
    # bound [lo, hi] on y, in a map and without one (-.inf/.inf: that side unbounded), for the systems that have it; changes take effect at the next request; [lo, hi], lo < hi, finite sides within 1e150
    bounds.y: [-.inf, .inf]
    # bound [lo, hi] on theta, in a map and without one (-.inf/.inf: that side unbounded), for the systems that have it; changes take effect at the next request; [lo, hi], lo < hi, finite sides within 1e150
    bounds.theta: [-.inf, .inf]
    # bound [lo, hi] on phi, in a map and without one (-.inf/.inf: that side unbounded), for the systems that have it; changes take effect at the next request; [lo, hi], lo < hi, finite sides within 1e150
    bounds.phi: [-.inf, .inf]
    # bound [lo, hi] on drive_force, in a map and without one (-.inf/.inf: that side unbounded), for the systems that have it; changes take effect at the next request; [lo, hi], lo < hi, finite sides within 1e150
    bounds.drive_force: [-.inf, .inf]
    # bound [lo, hi] on steering_torque, in a map and without one (-.inf/.inf: that side unbounded), for the systems that have it; changes take effect at the next request; [lo, hi], lo < hi, finite sides within 1e150
    bounds.steering_torque: [-.inf, .inf]
    # bound [lo, hi] on speed, in a map and without one (-.inf/.inf: that side unbounded), for the systems that have it; changes take effect at the next request; [lo, hi], lo < hi, finite sides within 1e150
    bounds.speed: [-.inf, .inf]
    # bound [lo, hi] on steering_rate, in a map and without one (-.inf/.inf: that side unbounded), for the systems that have it; changes take effect at the next request; [lo, hi], lo < hi, finite sides within 1e150
    bounds.steering_rate: [-.inf, .inf]
    # bound [lo, hi] on z, in a map and without one (-.inf/.inf: that side unbounded), for the systems that have it; changes take effect at the next request; [lo, hi], lo < hi, finite sides within 1e150
    bounds.z: [-.inf, .inf]
    # bound [lo, hi] on u1, in a map and without one (-.inf/.inf: that side unbounded), for the systems that have it; changes take effect at the next request; [lo, hi], lo < hi, finite sides within 1e150
    bounds.u1: [-.inf, .inf]
    # bound [lo, hi] on u2, in a map and without one (-.inf/.inf: that side unbounded), for the systems that have it; changes take effect at the next request; [lo, hi], lo < hi, finite sides within 1e150
    bounds.u2: [-.inf, .inf]
    # bound [lo, hi] on xdot, in a map and without one (-.inf/.inf: that side unbounded), for the systems that have it; changes take effect at the next request; [lo, hi], lo < hi, finite sides within 1e150
    bounds.xdot: [-.inf, .inf]
    # bound [lo, hi] on ydot, in a map and without one (-.inf/.inf: that side unbounded), for the systems that have it; changes take effect at the next request; [lo, hi], lo < hi, finite sides within 1e150
    bounds.ydot: [-.inf, .inf]
    # bound [lo, hi] on force, in a map and without one (-.inf/.inf: that side unbounded), for the systems that have it; changes take effect at the next request; [lo, hi], lo < hi, finite sides within 1e150
    bounds.force: [-.inf, .inf]
    # bound [lo, hi] on torque, in a map and without one (-.inf/.inf: that side unbounded), for the systems that have it; changes take effect at the next request; [lo, hi], lo < hi, finite sides within 1e150
    bounds.torque: [-.inf, .inf]
    # bound [lo, hi] on yaw_rate, in a map and without one (-.inf/.inf: that side unbounded), for the systems that have it; changes take effect at the next request; [lo, hi], lo < hi, finite sides within 1e150
    bounds.yaw_rate: [-.inf, .inf]
    # how far ahead of the node's clock an odometry stamp may be [s]; odometry stamped further ahead is refused (clocks that disagree, or use_sim_time set on one side only); in [0, 60]
    odom_future_tolerance: 0.1
