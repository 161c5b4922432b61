<?xml version="1.0"?>
<!--
  mavarm dialect: the messages and enums of the mavarm manipulator controller.

  Everything of common.xml (and so standard.xml and minimal.xml) is included: one dialect type
  serves the whole project. Our message ids live in 61000-61099 (unused in the MAVLink
  repository); MAVLink 2 only. See dialects/README.md for the compatibility rules: never
  renumber or reorder fields, add new fields only as <extensions/> at the end of a message.

  Frames: the arm base frame is the frame of the arm's first (fixed) link, as in the arm's
  model; the vehicle body frame is FRD, the world frame NED, as everywhere in MAVLink.
  Quaternions are [w, x, y, z], Hamilton convention, rotating vectors of the child frame into
  the parent frame (q_parent_child). Units are SI; a force is in N and a torque in N.m (the
  MAVLink schema has no unit name for them, so the description states it).
-->
<mavlink>
  <include>common.xml</include>
  <version>4</version>
  <dialect>0</dialect>
  <enums>
    <enum name="MANIPULATOR_STATE">
      <description>State of the manipulator controller's supervisor.</description>
      <entry value="0" name="MANIPULATOR_STATE_INIT">
        <description>Starting: configuration loaded, arm bus not yet read. Outputs off.</description>
      </entry>
      <entry value="1" name="MANIPULATOR_STATE_STANDBY">
        <description>Arm bus up, joints read, outputs off (limp or device-held, as configured).</description>
      </entry>
      <entry value="2" name="MANIPULATOR_STATE_HOLD">
        <description>Holding the current pose (the safe active state).</description>
      </entry>
      <entry value="3" name="MANIPULATOR_STATE_ACTIVE">
        <description>Tracking setpoints in the selected MANIPULATOR_MODE.</description>
      </entry>
      <entry value="4" name="MANIPULATOR_STATE_FAULT">
        <description>A fault is latched (see MANIPULATOR_FAULT); the arm is in its safe state until the faults are cleared.</description>
      </entry>
    </enum>
    <enum name="MANIPULATOR_MODE">
      <description>Control law used in MANIPULATOR_STATE_ACTIVE.</description>
      <entry value="0" name="MANIPULATOR_MODE_NONE">
        <description>No mode selected.</description>
      </entry>
      <entry value="1" name="MANIPULATOR_MODE_JOINT">
        <description>Joint-space PD (baseline), joint setpoints.</description>
      </entry>
      <entry value="2" name="MANIPULATOR_MODE_TASK_POSITION">
        <description>Operational-space position/orientation control, no force control.</description>
      </entry>
      <entry value="3" name="MANIPULATOR_MODE_TASK_POSITION_FORCE">
        <description>Parallel position/force control in operational space (sliding mode): position everywhere, force along the contact normal.</description>
      </entry>
      <entry value="4" name="MANIPULATOR_MODE_IMPEDANCE">
        <description>Operational-space impedance control (baseline).</description>
      </entry>
    </enum>
    <enum name="MANIPULATOR_FAULT" bitmask="true">
      <description>Fault flags of the manipulator controller. A set flag is latched until cleared with MANIPULATOR_COMMAND_CLEAR_FAULTS (if its cause is gone).</description>
      <entry value="1" name="MANIPULATOR_FAULT_BUS_TIMEOUT">
        <description>The arm bus stopped answering.</description>
      </entry>
      <entry value="2" name="MANIPULATOR_FAULT_DEVICE">
        <description>An arm device reported a hardware error.</description>
      </entry>
      <entry value="4" name="MANIPULATOR_FAULT_DEADLINE">
        <description>Control cycle deadlines were missed beyond the configured tolerance.</description>
      </entry>
      <entry value="8" name="MANIPULATOR_FAULT_JOINT_LIMIT">
        <description>A joint left its position, velocity or current envelope.</description>
      </entry>
      <entry value="16" name="MANIPULATOR_FAULT_FORCE_LIMIT">
        <description>The (estimated or measured) contact force exceeded its limit.</description>
      </entry>
      <entry value="32" name="MANIPULATOR_FAULT_VEHICLE_MOTION_STALE">
        <description>The vehicle's motion (ATTITUDE/HIGHRES_IMU from the autopilot) is too old for compensation.</description>
      </entry>
      <entry value="64" name="MANIPULATOR_FAULT_SETPOINT_STALE">
        <description>Not set since dialect version 4: a setpoint stream that stops is not a fault (the arm holds where it is, in HOLD, with an info STATUSTEXT). The value stays reserved so that older peers still parse; never reused.</description>
      </entry>
      <entry value="128" name="MANIPULATOR_FAULT_GCS_LOST">
        <description>Ground station heartbeat lost.</description>
      </entry>
      <entry value="256" name="MANIPULATOR_FAULT_ESTOP">
        <description>Emergency stop requested.</description>
      </entry>
      <entry value="512" name="MANIPULATOR_FAULT_HOLD_MOTION">
        <description>The arm moved while it was holding still (the tool or a joint faster than the hold watchdog allows, 1 s after the hold began): the arm was put in its safe mode (STANDBY). Latched until MANIPULATOR_COMMAND_CLEAR_FAULTS.</description>
      </entry>
    </enum>
    <enum name="MANIPULATOR_FRAME">
      <description>Frame of a manipulator setpoint.</description>
      <entry value="0" name="MANIPULATOR_FRAME_BASE">
        <description>Arm base frame (fixed to the vehicle).</description>
      </entry>
      <entry value="1" name="MANIPULATOR_FRAME_VEHICLE_FRD">
        <description>Vehicle body frame, FRD, origin at the vehicle's reference point.</description>
      </entry>
      <entry value="2" name="MANIPULATOR_FRAME_LOCAL_NED">
        <description>World frame NED of LOCAL_POSITION_NED: the target stays put while the vehicle moves.</description>
      </entry>
      <entry value="3" name="MANIPULATOR_FRAME_TOOL">
        <description>Tool frame at the current tool pose (relative motion).</description>
      </entry>
    </enum>
    <enum name="MANIPULATOR_SETPOINT_TYPE_MASK" bitmask="true">
      <description>Fields of MANIPULATOR_SETPOINT to ignore (a set bit means ignore, as in POSITION_TARGET_TYPEMASK).</description>
      <entry value="1" name="MANIPULATOR_SETPOINT_TYPE_MASK_POSITION_IGNORE">
        <description>Ignore x, y, z.</description>
      </entry>
      <entry value="2" name="MANIPULATOR_SETPOINT_TYPE_MASK_ORIENTATION_IGNORE">
        <description>Ignore q.</description>
      </entry>
      <entry value="4" name="MANIPULATOR_SETPOINT_TYPE_MASK_LINEAR_VELOCITY_IGNORE">
        <description>Ignore vx, vy, vz.</description>
      </entry>
      <entry value="8" name="MANIPULATOR_SETPOINT_TYPE_MASK_ANGULAR_VELOCITY_IGNORE">
        <description>Ignore wx, wy, wz.</description>
      </entry>
      <entry value="16" name="MANIPULATOR_SETPOINT_TYPE_MASK_FORCE_IGNORE">
        <description>Ignore force_normal (keep the current force setpoint).</description>
      </entry>
    </enum>
    <enum name="MANIPULATOR_COMMAND">
      <description>Commands of the manipulator controller. They travel as COMMAND_LONG (or COMMAND_INT) with the command field set to the MAV_CMD_USER_n of common.xml that has the same value (our dialect never adds entries to MAV_CMD: a receiver whose dialect does not know a MAV_CMD value drops the whole message), addressed to the manipulator's component id, and are answered with COMMAND_ACK.</description>
      <entry value="31010" name="MANIPULATOR_COMMAND_SET_MODE">
        <description>Sent as MAV_CMD_USER_1. Select the control mode and enter ACTIVE (from HOLD) or stay in HOLD. param1: MANIPULATOR_MODE. param2: 1 = enter ACTIVE now, 0 = only select. Other params unused (0). Denied in FAULT.</description>
      </entry>
      <entry value="31011" name="MANIPULATOR_COMMAND_ENABLE">
        <description>Sent as MAV_CMD_USER_2. param1: 0 = go to STANDBY (outputs off), 1 = go to HOLD (hold the current pose). Other params unused (0).</description>
      </entry>
      <entry value="31012" name="MANIPULATOR_COMMAND_CLEAR_FAULTS">
        <description>Sent as MAV_CMD_USER_3. Clear the latched faults whose cause is gone; the controller then goes to STANDBY. ACK is DENIED if a cause remains. With no fault latched it changes nothing: ACK ACCEPTED, the state and the task in progress (a move, a contact, a stream) go on. Params unused (0).</description>
      </entry>
      <entry value="31013" name="MANIPULATOR_COMMAND_TARE_FORCE">
        <description>Sent as MAV_CMD_USER_4. Take the current contact-force estimate as zero (bias removal, arm out of contact). Params unused (0).</description>
      </entry>
      <entry value="31000" name="MANIPULATOR_COMMAND_MOVE_JOINTS">
        <description>Sent as MAV_CMD_WAYPOINT_USER_1. Move the joints to a configuration along a smooth trajectory (long command: IN_PROGRESS, then ACCEPTED or FAILED). param1: duration [s] (0 = the controller's default speed). param2-param7: joint positions [rad or m] from the base outwards, joints 1 to 6 (jaws excluded: use MAV_CMD_DO_GRIPPER); NaN = keep that joint where it is. Denied with non-finite durations; rejected unless the arm is enabled (HOLD or ACTIVE).</description>
      </entry>
      <entry value="31001" name="MANIPULATOR_COMMAND_HOLD">
        <description>Sent as MAV_CMD_WAYPOINT_USER_2. Stop the current motion or task and hold the current pose (HOLD). Params unused (0). Rejected unless the arm is enabled.</description>
      </entry>
      <entry value="31002" name="MANIPULATOR_COMMAND_STOW">
        <description>Sent as MAV_CMD_WAYPOINT_USER_3. Move to the configured stowed configuration (long command). param1: duration [s] (0 = default). Rejected unless the arm is enabled.</description>
      </entry>
      <entry value="31003" name="MANIPULATOR_COMMAND_PROTECTIVE_STOP">
        <description>Sent as MAV_CMD_WAYPOINT_USER_4. Protective stop: abort everything, latch MANIPULATOR_FAULT_ESTOP and put the arm in its safe state. Accepted in every state. Params unused (0).</description>
      </entry>
      <entry value="31004" name="MANIPULATOR_COMMAND_TELEOP">
        <description>Sent as MAV_CMD_WAYPOINT_USER_5. param1: 1 = start teleoperation (tool velocity from MANUAL_CONTROL), 0 = stop it and hold. Starting is rejected unless the arm is enabled; stopping is always accepted.</description>
      </entry>
      <entry value="31005" name="MANIPULATOR_COMMAND_MOVE_TOOL">
        <description>Sent as MAV_CMD_SPATIAL_USER_1. Move the tool point to a pose in the arm base frame (long command). param1: duration [s] (0 = default speed). param2-param4: roll, pitch, yaw [rad] of q_base_tool (all three NaN = keep the current orientation). param5-param7: x, y, z [m], arm base frame. Denied with a non-finite position; rejected unless the arm is enabled.</description>
      </entry>
      <entry value="31006" name="MANIPULATOR_COMMAND_MOVE_TOOL_WORLD">
        <description>Sent as MAV_CMD_SPATIAL_USER_2. As MANIPULATOR_COMMAND_MOVE_TOOL, with the pose in the world frame of LOCAL_POSITION_NED (roll, pitch, yaw of q_ned_tool; x, y, z NED [m]): the target stays put while the vehicle moves.</description>
      </entry>
      <entry value="31007" name="MANIPULATOR_COMMAND_CONTACT">
        <description>Sent as MAV_CMD_SPATIAL_USER_3. Contact task (long command): approach along a direction until contact, then regulate the contact force. param1: force [N] (&gt; 0, at most the configured limit). param2: approach speed [m/s] (&gt; 0). param3: maximum travel along the direction before giving up [m] (&gt; 0). param4: unused (0). param5-param7: direction (arm base frame, from the tool into the surface; normalised by the receiver, must not be zero). Rejected unless the arm is enabled.</description>
      </entry>
      <entry value="31014" name="MANIPULATOR_COMMAND_SELECT_CONTROLLER">
        <description>Sent as MAV_CMD_USER_5. Select the control law. param1: MANIPULATOR_CONTROLLER. Rejected while ACTIVE (switch laws while holding or in standby).</description>
      </entry>
      <entry value="31008" name="MANIPULATOR_COMMAND_CONTROL">
        <description>Sent as MAV_CMD_SPATIAL_USER_4 (params 5-7 unused). Take or release control of the arm (one owner at a time, as gimbal protocol v2's primary control; the owner in MANIPULATOR_STATUS). param1: 1 = take control, 0 = release it. Taking is DENIED, with the owner's name, while another client has control, unless the sender is the pilot (the sender of MANUAL_CONTROL) and mavlink.pilot_takes_control is set; releasing is DENIED to anyone but the owner. While nobody has control the first motion command's sender takes it; motion commands from others are DENIED with the owner's name; an owner not heard for OWNER_TIMEOUT_S loses control and the arm holds. MANIPULATOR_COMMAND_PROTECTIVE_STOP is accepted from anyone, always; reading state and parameters is open to all.</description>
      </entry>
    </enum>
    <enum name="MANIPULATOR_CONTROLLER">
      <description>Control law of the manipulator controller (MANIPULATOR_COMMAND_SELECT_CONTROLLER, parameter CTRL_KIND).</description>
      <entry value="0" name="MANIPULATOR_CONTROLLER_SMC">
        <description>Parallel position/force sliding-mode control in operational space (the seed paper's law).</description>
      </entry>
      <entry value="1" name="MANIPULATOR_CONTROLLER_IMPEDANCE">
        <description>Operational-space impedance control (baseline).</description>
      </entry>
      <entry value="2" name="MANIPULATOR_CONTROLLER_CTPD">
        <description>Computed-torque PD in operational space (baseline).</description>
      </entry>
      <entry value="3" name="MANIPULATOR_CONTROLLER_JOINTPD">
        <description>Joint-space PD with gravity and buoyancy compensation (baseline).</description>
      </entry>
    </enum>
    <enum name="MANIPULATOR_WRENCH_SOURCE">
      <description>Where a contact wrench comes from.</description>
      <entry value="0" name="MANIPULATOR_WRENCH_SOURCE_NONE">
        <description>No estimate (the fields are NaN).</description>
      </entry>
      <entry value="1" name="MANIPULATOR_WRENCH_SOURCE_OBSERVER">
        <description>Generalised-momentum observer on the dynamic model (no sensor).</description>
      </entry>
      <entry value="2" name="MANIPULATOR_WRENCH_SOURCE_RESIDUAL">
        <description>Measured joint torque (motor current) minus the model's torque (no sensor).</description>
      </entry>
      <entry value="3" name="MANIPULATOR_WRENCH_SOURCE_SENSOR">
        <description>Wrist force/torque sensor.</description>
      </entry>
    </enum>
    <enum name="MANIPULATOR_JOINT_LIMIT" bitmask="true">
      <description>What held a joint back in the last control cycle (MANIPULATOR_JOINT_STATE.limit_flags): the limiter's clamps, per joint.</description>
      <entry value="1" name="MANIPULATOR_JOINT_LIMIT_POSITION_MIN">
        <description>Within the soft margin of its lower position limit (or past it): torque towards the limit is scaled down.</description>
      </entry>
      <entry value="2" name="MANIPULATOR_JOINT_LIMIT_POSITION_MAX">
        <description>Within the soft margin of its upper position limit (or past it).</description>
      </entry>
      <entry value="4" name="MANIPULATOR_JOINT_LIMIT_VELOCITY">
        <description>Faster than the soft fraction of its velocity limit: the velocity clamp damped it.</description>
      </entry>
      <entry value="8" name="MANIPULATOR_JOINT_LIMIT_EFFORT">
        <description>The torque asked for exceeded the joint's effort limit and was clamped.</description>
      </entry>
      <entry value="16" name="MANIPULATOR_JOINT_LIMIT_TASK">
        <description>A task-space limit (contact force or tool speed) changed this joint's torque.</description>
      </entry>
      <entry value="32" name="MANIPULATOR_JOINT_LIMIT_NON_FINITE">
        <description>The law's output was not finite and was replaced by zero.</description>
      </entry>
    </enum>
    <enum name="MANIPULATOR_GRIP" bitmask="true">
      <description>What the jaws are doing and holding (MANIPULATOR_STATUS.grip_flags).</description>
      <entry value="1" name="MANIPULATOR_GRIP_SQUEEZING">
        <description>The jaws squeeze with the grip current (GRAB, or HOLD on a grasp; parameter GRIP_CURRENT_A).</description>
      </entry>
      <entry value="2" name="MANIPULATOR_GRIP_GRASPED">
        <description>The jaws stalled on an object before they closed: they hold it (grasp_width wide).</description>
      </entry>
      <entry value="4" name="MANIPULATOR_GRIP_LOST">
        <description>A held grasp was lost (the jaws closed further, or their current dropped) since the last grasp.</description>
      </entry>
    </enum>
    <enum name="MANIPULATOR_OWNER">
      <description>Who has control of the arm (MANIPULATOR_COMMAND_CONTROL).</description>
      <entry value="0" name="MANIPULATOR_OWNER_NONE">
        <description>Nobody: the first motion command's sender takes control.</description>
      </entry>
      <entry value="1" name="MANIPULATOR_OWNER_MAVLINK">
        <description>A MAVLink client: owner_system, owner_component.</description>
      </entry>
      <entry value="2" name="MANIPULATOR_OWNER_WEB">
        <description>The operator's web page.</description>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="61000" name="MANIPULATOR_STATUS">
      <description>State of the manipulator controller, streamed by the manipulator component (default 2 Hz, parameter TLM_STATUS_HZ).</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Timestamp (time since the controller started).</field>
      <field type="uint8_t" name="state" enum="MANIPULATOR_STATE">Supervisor state.</field>
      <field type="uint8_t" name="mode" enum="MANIPULATOR_MODE">Selected control mode.</field>
      <field type="uint32_t" name="fault_flags" enum="MANIPULATOR_FAULT" display="bitmask">Latched faults.</field>
      <field type="float" name="x" units="m">Tool position in the arm base frame, x.</field>
      <field type="float" name="y" units="m">Tool position in the arm base frame, y.</field>
      <field type="float" name="z" units="m">Tool position in the arm base frame, z.</field>
      <field type="float[4]" name="q">Tool orientation q_base_tool [w, x, y, z].</field>
      <field type="float[3]" name="force">Estimated (or measured) contact force on the tool, arm base frame [N]. NaN if unknown.</field>
      <field type="float[3]" name="torque">Estimated (or measured) contact torque on the tool about the tool point, arm base frame [N.m]. NaN if unknown.</field>
      <field type="float" name="force_setpoint">Current normal force setpoint [N] (0 if no force control).</field>
      <field type="float" name="cycle_rate" units="Hz">Measured control cycle rate.</field>
      <field type="uint32_t" name="deadline_misses">Control cycles that missed their deadline since start.</field>
      <extensions/>
      <field type="uint8_t" name="grip_flags" enum="MANIPULATOR_GRIP" display="bitmask">What the jaws are doing and holding.</field>
      <field type="float" name="jaw_opening" units="m">The jaws' opening (0 closed). NaN if the arm has no jaws or they were not read.</field>
      <field type="float" name="grasp_width" units="m">The width of the object the jaws hold. NaN if they hold none.</field>
      <field type="float" name="force_blind_time" units="s">How long the sensorless contact-force estimate has been blind in contact (the joints that carry the push held by their friction, so that the estimate is the last force they showed, not the force now; the force loop then holds the push where it was): 0 while it sees, out of contact, or with the wrist sensor.</field>
      <field type="uint8_t" name="owner" enum="MANIPULATOR_OWNER">Who has control of the arm (MANIPULATOR_COMMAND_CONTROL).</field>
      <field type="uint8_t" name="owner_system">System id of the owner (MANIPULATOR_OWNER_MAVLINK), else 0.</field>
      <field type="uint8_t" name="owner_component">Component id of the owner (MANIPULATOR_OWNER_MAVLINK), else 0.</field>
    </message>
    <message id="61001" name="MANIPULATOR_JOINT_STATE">
      <description>Joint state of the arm as read from the bus (up to 8 joints), streamed by the manipulator component (default 20 Hz, parameter TLM_JOINT_HZ).</description>
      <field type="uint64_t" name="time_usec" units="us">Timestamp (time since the controller started) of the bus read.</field>
      <field type="uint8_t" name="count">Number of valid joints (entries beyond it are NaN).</field>
      <field type="float[8]" name="position">Joint positions, from the base outwards: rad (rotary) or m (linear, e.g. jaws).</field>
      <field type="float[8]" name="velocity">Joint velocities: rad/s (rotary) or m/s (linear).</field>
      <field type="float[8]" name="current">Motor currents [A].</field>
      <extensions/>
      <field type="float[8]" name="torque">Joint torques measured from the motor currents through each joint's transmission (torque constant, gear ratio, efficiency): N.m (rotary) or N (linear). NaN beyond count.</field>
      <field type="float[8]" name="torque_setpoint">Joint torques commanded in the last cycle, after the limiter: N.m (rotary) or N (linear). NaN beyond count, or when the outputs are off.</field>
      <field type="uint8_t[8]" name="limit_flags" enum="MANIPULATOR_JOINT_LIMIT" display="bitmask">What the limiter did to each joint in the last cycle.</field>
    </message>
    <message id="61002" name="MANIPULATOR_SETPOINT">
      <description>Task-space setpoint of the tool: pose, velocity feed-forward and normal force. Sent by the ground station (or a script) at the rate it wants; the controller follows the last one; when the stream stops while ACTIVE the arm goes to HOLD where it is, with an info STATUSTEXT (the end of a stream is not a fault).</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Sender's timestamp.</field>
      <field type="uint8_t" name="target_system">System ID of the manipulator.</field>
      <field type="uint8_t" name="target_component">Component ID of the manipulator.</field>
      <field type="uint8_t" name="frame" enum="MANIPULATOR_FRAME">Frame of the pose and velocities.</field>
      <field type="uint16_t" name="type_mask" enum="MANIPULATOR_SETPOINT_TYPE_MASK" display="bitmask">Fields to ignore.</field>
      <field type="float" name="x" units="m">Tool position, x.</field>
      <field type="float" name="y" units="m">Tool position, y.</field>
      <field type="float" name="z" units="m">Tool position, z.</field>
      <field type="float[4]" name="q">Tool orientation q_frame_tool [w, x, y, z].</field>
      <field type="float" name="vx" units="m/s">Tool linear velocity feed-forward, x.</field>
      <field type="float" name="vy" units="m/s">Tool linear velocity feed-forward, y.</field>
      <field type="float" name="vz" units="m/s">Tool linear velocity feed-forward, z.</field>
      <field type="float" name="wx" units="rad/s">Tool angular velocity feed-forward, x.</field>
      <field type="float" name="wy" units="rad/s">Tool angular velocity feed-forward, y.</field>
      <field type="float" name="wz" units="rad/s">Tool angular velocity feed-forward, z.</field>
      <field type="float" name="force_normal">Normal force setpoint [N], pushing along the contact normal set by MANIPULATOR_FORCE_SETPOINT (or the tool's approach axis if none).</field>
    </message>
    <message id="61003" name="MANIPULATOR_FORCE_SETPOINT">
      <description>Force-control setpoint: the desired contact wrench and how to approach the contact. Used in MANIPULATOR_MODE_TASK_POSITION_FORCE.</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Sender's timestamp.</field>
      <field type="uint8_t" name="target_system">System ID of the manipulator.</field>
      <field type="uint8_t" name="target_component">Component ID of the manipulator.</field>
      <field type="uint8_t" name="frame" enum="MANIPULATOR_FRAME">Frame of the vectors.</field>
      <field type="float[3]" name="force">Desired contact force exerted by the tool [N]; its direction is the contact normal.</field>
      <field type="float[3]" name="torque">Desired contact torque [N.m] (usually 0).</field>
      <field type="float" name="approach_speed" units="m/s">Speed along the normal while seeking contact (0 = controller default).</field>
      <field type="float" name="max_force">Force limit for this task [N], at most the configured limit (0 = configured limit).</field>
    </message>
    <message id="61004" name="MANIPULATOR_TOOL_STATE">
      <description>Tool-point pose and twist in the arm base frame and in the world frame, streamed by the manipulator component (default 20 Hz).</description>
      <field type="uint64_t" name="time_usec" units="us">Timestamp (time since the controller started) of the joint state the pose was computed from.</field>
      <field type="float" name="x" units="m">Tool position in the arm base frame, x.</field>
      <field type="float" name="y" units="m">Tool position in the arm base frame, y.</field>
      <field type="float" name="z" units="m">Tool position in the arm base frame, z.</field>
      <field type="float[4]" name="q">Tool orientation q_base_tool [w, x, y, z].</field>
      <field type="float" name="vx" units="m/s">Tool linear velocity relative to the base, arm base frame, x.</field>
      <field type="float" name="vy" units="m/s">Tool linear velocity relative to the base, arm base frame, y.</field>
      <field type="float" name="vz" units="m/s">Tool linear velocity relative to the base, arm base frame, z.</field>
      <field type="float" name="wx" units="rad/s">Tool angular velocity relative to the base, arm base frame, x.</field>
      <field type="float" name="wy" units="rad/s">Tool angular velocity relative to the base, arm base frame, y.</field>
      <field type="float" name="wz" units="rad/s">Tool angular velocity relative to the base, arm base frame, z.</field>
      <field type="float" name="x_ned" units="m">Tool position in the world frame of LOCAL_POSITION_NED, north (NaN if the vehicle's position is unknown).</field>
      <field type="float" name="y_ned" units="m">Tool position, world frame, east (NaN if unknown).</field>
      <field type="float" name="z_ned" units="m">Tool position, world frame, down (NaN if unknown).</field>
      <field type="float[4]" name="q_ned">Tool orientation q_ned_tool [w, x, y, z] (NaN if the vehicle's attitude is unknown).</field>
    </message>
    <message id="61005" name="MANIPULATOR_WRENCH">
      <description>Contact wrench on the tool and the force setpoint, streamed by the manipulator component (default 20 Hz).</description>
      <field type="uint64_t" name="time_usec" units="us">Timestamp (time since the controller started) of the estimate.</field>
      <field type="float[3]" name="force">Contact force exerted on the tool, arm base frame [N]. NaN if unknown.</field>
      <field type="float[3]" name="torque">Contact torque on the tool about the tool point, arm base frame [N.m]. NaN if unknown.</field>
      <field type="float" name="force_setpoint">Normal force setpoint [N] (0 without force control).</field>
      <field type="float" name="force_limit">Force limit in force for the current task [N].</field>
      <field type="uint8_t" name="source" enum="MANIPULATOR_WRENCH_SOURCE">Where the wrench comes from.</field>
      <extensions/>
      <field type="float[3]" name="guard_force">The contact force on the tool that the force limit judges, arm base frame [N]: the wrist sensor's reading, or sensorless the model's estimate, never tared while the tool moves (the force field above is the law's own, whose zero it tracks in free motion). NaN if unknown.</field>
      <field type="float" name="guard_uncertainty">How far guard_force may be from the true force (a bound on the norm of the error) [N]: the sensor's accuracy, or what the model's errors allow at this pose. NaN if unknown.</field>
      <field type="uint8_t" name="guard_source" enum="MANIPULATOR_WRENCH_SOURCE">Where guard_force comes from.</field>
    </message>
    <message id="61006" name="MANIPULATOR_LINK_STATS">
      <description>What the manipulator component did with its MAVLink input since it started, all links together: every frame taken in or dropped, by cause (default 1 Hz, parameter TLM_LINK_HZ). Counters wrap at 2^32.</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Timestamp (time since the controller started).</field>
      <field type="uint32_t" name="frames_ok">Frames taken in: length, message id and CRC right (and the signature, on a signed link).</field>
      <field type="uint32_t" name="junk_bytes" units="bytes">Bytes that were not part of any frame.</field>
      <field type="uint32_t" name="crc">Frames dropped for a checksum mismatch.</field>
      <field type="uint32_t" name="unknown_id">Frames dropped for a message id this dialect does not have.</field>
      <field type="uint32_t" name="bad_flags">Frames dropped for MAVLink 2 incompatibility flags we do not implement.</field>
      <field type="uint32_t" name="truncated">Frames cut short (by the end of a datagram, or a closed stream).</field>
      <field type="uint32_t" name="bad_payload">Frames whose payload did not decode (and that carried no command to answer).</field>
      <field type="uint32_t" name="bad_signature">Frames dropped for a signature that does not match the link's key.</field>
      <field type="uint32_t" name="replay">Signed frames dropped as replays (not newer than the last of their stream, or more than a minute old).</field>
      <field type="uint32_t" name="unsigned">Unsigned frames dropped on links that refuse them.</field>
      <field type="uint32_t" name="not_allowed">Commands, setpoints and parameter sets dropped because their system id is not in the allowed list.</field>
      <field type="uint32_t" name="not_for_us">Frames addressed to another system or component (wrong target).</field>
      <field type="uint32_t" name="undecodable">Frames with a right CRC whose payload our dialect refuses (e.g. an unknown command value; COMMAND_LONG and COMMAND_INT among them are answered UNSUPPORTED).</field>
      <field type="uint32_t" name="commands">Commands received (COMMAND_LONG and COMMAND_INT for us).</field>
      <field type="uint32_t" name="commands_unsupported">Commands answered MAV_RESULT_UNSUPPORTED.</field>
      <field type="uint32_t" name="setpoints_rejected">Setpoints refused (non-finite or out-of-range fields, or sent while disabled).</field>
    </message>
    <message id="61007" name="MANIPULATOR_JOINT_SETPOINT">
      <description>Streamed joint-space setpoint, ground station -> manipulator, while enabled. Each one replaces the last; the joint reference walks to it (extrapolated with the velocity feed-forward) no faster than the configured joint speed. When none arrives for timeout_ms the stream has ended: the arm goes to HOLD where it is, with an info STATUSTEXT (not a fault). A target outside a joint's limits refuses the whole setpoint.</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Sender's timestamp.</field>
      <field type="uint8_t" name="target_system">System ID of the manipulator.</field>
      <field type="uint8_t" name="target_component">Component ID of the manipulator.</field>
      <field type="float[8]" name="position">Joint targets, from the base outwards: rad (rotary) or m (linear); NaN keeps a joint's last target.</field>
      <field type="float[8]" name="velocity">Joint velocity feed-forward: rad/s or m/s; NaN is 0.</field>
      <field type="uint16_t" name="timeout_ms" units="ms">How long this setpoint stands without a newer one (0: 500 ms; at most 5000).</field>
    </message>
  </messages>
</mavlink>
