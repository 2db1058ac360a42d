<?xml version="1.0"?>
<!-- swarmcov MAVLink 2 dialect: coverage-control telemetry on top of common.
     Message ids sit in 59000-59099: no message of any dialect shipped with pymavlink
     2.4.50 uses them (tests/protocol/test_dialect.py walks every one), and they are
     outside every range all.xml allocates (common 0-10000, uAvionix 10001-10999,
     ArduPilot 11000-11999, ASLUAV, icarous 42000-42999, Herelink/CubePilot
     50000-50099, csAirLink 52000-52099, storm32/AVSSUAS 60000-60099; new allocations
     grow up from 52100). Private use, not an allocated range.
     Regenerate with `python -m protocol.generate`. -->
<mavlink>
  <include>common.xml</include>
  <version>3</version>
  <dialect>50</dialect>
  <enums>
    <enum name="COVERAGE_CONTROLLER">
      <description>Coverage control law running on a robot.</description>
      <entry value="0" name="COVERAGE_CONTROLLER_LLOYD">
        <description>Cortes/Lloyd gradient law u = M (C - z), paper eq. (7).</description>
      </entry>
      <entry value="1" name="COVERAGE_CONTROLLER_SCAT">
        <description>Pimenta et al. exact law, paper eq. (18).</description>
      </entry>
      <entry value="2" name="COVERAGE_CONTROLLER_RAFC">
        <description>Robust adaptive fuzzy law, paper eq. (21), adapted by eqs. (33)-(36).</description>
      </entry>
    </enum>
    <enum name="COVERAGE_STATE_FLAGS" bitmask="true">
      <description>Validity and status bits of COVERAGE_STATE.</description>
      <entry value="1" name="COVERAGE_STATE_FLAGS_VALID">
        <description>The cell and its moments were computed this step.</description>
      </entry>
      <entry value="2" name="COVERAGE_STATE_FLAGS_SATURATED">
        <description>The velocity command hit the speed limit.</description>
      </entry>
      <entry value="4" name="COVERAGE_STATE_FLAGS_NO_POSITION">
        <description>No valid own position estimate: the robot commands zero velocity.</description>
      </entry>
      <entry value="8" name="COVERAGE_STATE_FLAGS_GAIN_GUARD">
        <description>The adaptive law's gradient estimate was near zero and the guard acted.</description>
      </entry>
      <entry value="16" name="COVERAGE_STATE_FLAGS_GUARD_RESET">
        <description>A filter or law produced a non-finite or divergent value within the last second and was reset (the node counts resets).</description>
      </entry>
      <entry value="32" name="COVERAGE_STATE_FLAGS_TABLE_FULL">
        <description>The neighbour table is full: it keeps the nearest neighbours and evicts the farthest or presumed dead (the node counts evictions).</description>
      </entry>
    </enum>
    <enum name="COVERAGE_FLIGHT_STATE">
      <description>State of a robot's flight manager (firmware/flight.py).</description>
      <entry value="0" name="COVERAGE_FLIGHT_STATE_NONE">
        <description>No flight manager: an ideal vehicle driven directly (the firmware is the vehicle).</description>
      </entry>
      <entry value="1" name="COVERAGE_FLIGHT_STATE_DISCOVER">
        <description>Waiting for the autopilot's HEARTBEAT on the vehicle link.</description>
      </entry>
      <entry value="2" name="COVERAGE_FLIGHT_STATE_STREAMS">
        <description>Autopilot found; position and status streams requested, not yet arriving.</description>
      </entry>
      <entry value="3" name="COVERAGE_FLIGHT_STATE_ALIGN">
        <description>Position arrives; waiting for the EKF origin (GPS_GLOBAL_ORIGIN) and HOME_POSITION.</description>
      </entry>
      <entry value="4" name="COVERAGE_FLIGHT_STATE_READY">
        <description>Aligned to the mission plane; waiting for a start (MAV_CMD_MISSION_START or COV_AUTO_START).</description>
      </entry>
      <entry value="5" name="COVERAGE_FLIGHT_STATE_GUIDED">
        <description>ArduPilot: GUIDED asked for, before arming.</description>
      </entry>
      <entry value="6" name="COVERAGE_FLIGHT_STATE_ARM">
        <description>Arming asked for.</description>
      </entry>
      <entry value="7" name="COVERAGE_FLIGHT_STATE_TAKEOFF">
        <description>Taking off to COV_ALT_M.</description>
      </entry>
      <entry value="8" name="COVERAGE_FLIGHT_STATE_PRE_OFFBOARD">
        <description>PX4: streaming setpoints, then OFFBOARD asked for.</description>
      </entry>
      <entry value="9" name="COVERAGE_FLIGHT_STATE_COVER">
        <description>Covering: the law's velocity streamed, altitude held.</description>
      </entry>
      <entry value="10" name="COVERAGE_FLIGHT_STATE_HOLD">
        <description>Holding position (no neighbour heard, or ground station lost with COV_GCS_ACT = 1).</description>
      </entry>
      <entry value="11" name="COVERAGE_FLIGHT_STATE_POS_LOST">
        <description>Own position lost: holding the last good position, landing after COV_POSLOSS_MS.</description>
      </entry>
      <entry value="12" name="COVERAGE_FLIGHT_STATE_LANDING">
        <description>Land or RTL commanded.</description>
      </entry>
      <entry value="13" name="COVERAGE_FLIGHT_STATE_LANDED">
        <description>On the ground and disarmed.</description>
      </entry>
      <entry value="14" name="COVERAGE_FLIGHT_STATE_AP_LOST">
        <description>Autopilot heartbeat lost: not commanding.</description>
      </entry>
      <entry value="15" name="COVERAGE_FLIGHT_STATE_TAKEN_OVER">
        <description>Mode changed or disarmed by someone else: not commanding until a new start.</description>
      </entry>
      <entry value="16" name="COVERAGE_FLIGHT_STATE_UNSUPPORTED">
        <description>MAVLink 1 or unknown autopilot: the robot does not fly.</description>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="59000" name="COVERAGE_STATE">
      <description>One robot's view of its Voronoi cell and control law, in the coverage plane (x east, y north, metres).</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Timestamp (time since robot boot).</field>
      <field type="float" name="pos_x" units="m">Own position estimate used by the control step, x (east).</field>
      <field type="float" name="pos_y" units="m">Own position estimate used by the control step, y (north).</field>
      <field type="float" name="centroid_x" units="m">Cell centroid C_V, x (eq. (6)). NaN if the cell is invalid.</field>
      <field type="float" name="centroid_y" units="m">Cell centroid C_V, y (eq. (6)). NaN if the cell is invalid.</field>
      <field type="float" name="mass">Cell mass M_V = integral of phi over the cell (eq. (4)), m^2.</field>
      <field type="float" name="error">Coverage error E_i = M_V |C_V - z|^2 (eq. (9)), m^4.</field>
      <field type="float" name="cmd_vx" units="m/s">Commanded velocity, x (east).</field>
      <field type="float" name="cmd_vy" units="m/s">Commanded velocity, y (north).</field>
      <field type="float" name="theta_f_norm">Frobenius norm of the adaptive weights of F-hat (0 unless RAFC).</field>
      <field type="float" name="theta_g_norm">Frobenius norm of the adaptive weights of G-hat (0 unless RAFC).</field>
      <field type="uint16_t" name="rejected_inputs">Inputs rejected as non-finite or out of domain since boot (wraps).</field>
      <field type="uint8_t" name="controller" enum="COVERAGE_CONTROLLER">Active control law.</field>
      <field type="uint8_t" name="neighbours">Neighbours trusted for the cell this step.</field>
      <field type="uint8_t" name="cell_vertices">Vertices of the cell polygon.</field>
      <field type="uint8_t" name="flags" enum="COVERAGE_STATE_FLAGS" display="bitmask">Status bits.</field>
      <extensions/>
      <field type="uint8_t" name="flight_state" enum="COVERAGE_FLIGHT_STATE">Flight manager state (0: ideal vehicle, no flight manager).</field>
    </message>
    <message id="59001" name="COVERAGE_TIMING">
      <description>Scheduler health of one robot: task slips and overruns (ArduPilot AP_Scheduler style).</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Timestamp (time since robot boot).</field>
      <field type="uint32_t" name="ticks">Base-rate ticks executed since boot.</field>
      <field type="uint16_t" name="slips">Ticks that started late by more than one base period (real-time mode; 0 in lockstep).</field>
      <field type="uint16_t" name="overruns">Control steps that exceeded their time budget (real-time mode; 0 in lockstep).</field>
      <field type="uint16_t" name="frames_bad">Received frames dropped for a bad CRC, bad signature or malformed header.</field>
      <field type="uint16_t" name="frames_ok">Received frames accepted (wraps).</field>
    </message>
    <message id="59002" name="COVERAGE_DETECTION">
      <description>Intruder detections from a robot's perception, on its vehicle link, in the coverage plane (x east, y north, metres). Entry i is the intruder of track id i, so each track keeps its own estimator on the robot.</description>
      <field type="uint64_t" name="time_usec" units="us">Timestamp of the detections (sender's clock).</field>
      <field type="float[16]" name="x" units="m">Detected positions, x (east).</field>
      <field type="float[16]" name="y" units="m">Detected positions, y (north).</field>
      <field type="uint8_t" name="count">Number of valid entries in x and y (0..16).</field>
    </message>
  </messages>
</mavlink>
