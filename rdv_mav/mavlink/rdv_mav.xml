<?xml version="1.0"?>
<!-- rdv-mav dialect: common.xml plus the neighbour link, the bridge's replay record and the relative sensor.
     Regenerate rdv_mav/mavlink/rdv_mav_dialect.py with:  python tools/gen_dialect.py
     Message ids 44100-44199 are private to rdv-mav (unused by every dialect pymavlink ships). -->
<mavlink>
  <include>common.xml</include>
  <version>3</version>
  <dialect>44</dialect>
  <messages>
    <message id="44100" name="RDV_NEIGHBOUR_STATE">
      <description>One vehicle's state and thrust values for its neighbours, all sampled at one control instant (atomic). Frame: the shared NED datum of the scenario (sitl.home / bridge datum), FRD body. Sent once per control tick, unicast to each configured neighbour (or through the SITL's simulated radio in lockstep).</description>
      <field type="uint64_t" name="time_usec" units="us">Control instant the state refers to, on the sender's autopilot clock (time since boot).</field>
      <field type="uint32_t" name="seq">Per-sender sequence number, +1 per message (detects loss, duplicates, reordering).</field>
      <field type="double" name="x" units="m">Position north in the shared NED datum.</field>
      <field type="double" name="y" units="m">Position east in the shared NED datum.</field>
      <field type="double" name="z" units="m">Position down in the shared NED datum.</field>
      <field type="float" name="vx" units="m/s">Velocity north.</field>
      <field type="float" name="vy" units="m/s">Velocity east.</field>
      <field type="float" name="vz" units="m/s">Velocity down.</field>
      <field type="float[4]" name="q">Attitude estimate, unit quaternion (w, x, y, z), FRD body to NED.</field>
      <field type="float" name="rollspeed" units="rad/s">Body rate about body x (gyro).</field>
      <field type="float" name="pitchspeed" units="rad/s">Body rate about body y.</field>
      <field type="float" name="yawspeed" units="rad/s">Body rate about body z.</field>
      <field type="float" name="u" units="N">Thrust magnitude u of the rendezvous controller at this instant.</field>
      <field type="float" name="u_dot" units="N/s">Its time derivative.</field>
      <field type="uint8_t" name="vehicle_id">Sender's 1-based vehicle id in the scenario.</field>
      <field type="uint8_t" name="flags">Bit 0: the sender's controller is active (in OFFBOARD); bit 1: the sender's own data was stale.</field>
    </message>
    <message id="44101" name="RDV_BRIDGE_TICK">
      <description>The bridge's own record of one control tick, written to its .tlog only (never sent): what offline replay needs to re-execute the tick exactly.</description>
      <field type="uint64_t" name="time_usec" units="us">Control instant, autopilot clock.</field>
      <field type="uint32_t" name="tick">Tick counter since the bridge started.</field>
      <field type="uint32_t" name="att_time_boot_ms" units="ms">Stamp of the ATTITUDE_QUATERNION used.</field>
      <field type="uint32_t" name="pos_time_boot_ms" units="ms">Stamp of the LOCAL_POSITION_NED used.</field>
      <field type="uint8_t[8]" name="neighbour_ids">Vehicle ids of the neighbour samples used (0 = none).</field>
      <field type="uint32_t[8]" name="neighbour_seqs">Sequence numbers of the RDV_NEIGHBOUR_STATE samples used.</field>
      <field type="float[8]" name="fades">Weight multiplier applied to each of those neighbours.</field>
      <field type="float[3]" name="rates" units="rad/s">Body-rate setpoint sent (rate mode).</field>
      <field type="float[3]" name="torque" units="N.m">Torque setpoint sent (torque mode).</field>
      <field type="float" name="thrust">Normalised thrust sent.</field>
      <field type="float" name="u" units="N">Controller thrust magnitude.</field>
      <field type="float" name="u_dot" units="N/s">Its derivative.</field>
      <field type="uint16_t" name="compute_us" units="us">Wall time spent computing the tick.</field>
      <field type="uint8_t" name="flags">Bit 0: setpoint sent; bit 1: guard replaced a non-finite setpoint by hover; bit 2: guard clipped; bit 3: in OFFBOARD.</field>
      <extensions/>
      <field type="uint32_t" name="compute_us32" units="us">Wall time spent computing the tick, not clipped (compute_us saturates at 65535); 0 in logs written before it existed.</field>
      <field type="uint32_t" name="wall_interval_us" units="us">Wall-clock time since this bridge's previous tick: the loop period in realtime; in lockstep, what one lockstep round (SITL step and every bridge's answer) cost in wall time. 0 for the first tick and in logs written before it existed.</field>
    </message>
    <message id="44102" name="RDV_PHASE">
      <description>Flight-phase agreement between the bridges (docs/phases.md): each bridge's phase, which vehicles it knows to be ready at the start point and which to have confirmed the start time, and the agreed start time (the max of all proposals). Flooded over the neighbour link (graph neighbours, or the SITL's radio in lockstep) at a few Hz; also the land-all request of `rdv-mav land` (vehicle_id 0). Signed when the scenario's signing keys are configured.</description>
      <field type="uint64_t" name="time_usec" units="us">Send time on the shared clock (realtime: Unix time; lockstep: the SITL's time since boot).</field>
      <field type="uint64_t" name="start_usec" units="us">Proposed start time on the same clock: the max of the proposals known to the sender (0 = none yet).</field>
      <field type="uint32_t" name="ready_mask">Bit j-1: vehicle j is known to be hovering at its start point, ready to hand over (the sender's own bit is its own statement; the others are what it heard, never trusted by a receiver for itself or its direct neighbours).</field>
      <field type="uint32_t" name="confirmed_mask">Bit j-1: vehicle j is known to have seen every vehicle ready with this start_usec (same trust rule as ready_mask).</field>
      <field type="uint16_t" name="land_seq">Sequence number of the newest land-all request of land_origin the sender knows (0 = none): a higher value than the receiver knows from that origin means land now.</field>
      <field type="uint8_t" name="vehicle_id">Sender's 1-based vehicle id in the scenario; 0: the operator's `rdv-mav land`.</field>
      <field type="uint8_t" name="phase">Sender's flight phase (rdv_mav/bridge/supervisor/agreement.py FlightPhase, by its index).</field>
      <field type="uint8_t" name="flags">Bit 0: the sender is ready; bit 1: it has confirmed; bit 2: it failed (will not hand over).</field>
      <extensions/>
      <field type="uint32_t" name="run_id">The run this message belongs to (bridge.phases.run_id, drawn by `rdv-mav swarm` per realtime run; 0 = not bound to a run). A receiver with a run id drops every message of another.</field>
      <field type="uint8_t" name="land_origin">Who asked for the land in land_seq: 0 = the operator (`rdv-mav land`; relayed when vehicle_id is not 0), j = vehicle j itself.</field>
    </message>
    <message id="44103" name="RDV_RELATIVE_POSE">
      <description>One relative observation by the sending vehicle's onboard sensor (relative sensing, docs/sensing.md): the pose of the observed vehicle in the observer's own FRD body frame, no shared frame involved. Sent by the observer's sensor component (the bundled SITL: MAV_COMP_ID_CAMERA 100, sensing.mode = "relative") with the observer's system id, to its bridge like telemetry; a camera pipeline on a companion computer sends the same message. Never relayed over the neighbour link.</description>
      <field type="uint64_t" name="time_usec" units="us">Exposure time: when the pose held, on the observer's autopilot clock (time since boot, the clock of ATTITUDE_QUATERNION.time_boot_ms, in µs); not the delivery time.</field>
      <field type="float" name="x" units="m">Observed vehicle's position relative to the observer, along the observer's body x (forward): R_i^T (x_j - x_i).</field>
      <field type="float" name="y" units="m">Along the observer's body y (right).</field>
      <field type="float" name="z" units="m">Along the observer's body z (down).</field>
      <field type="float[4]" name="q">Relative attitude q_ij = q_i* (x) q_j, unit quaternion (w, x, y, z), Hamilton: rotates the observed vehicle's FRD body coordinates into the observer's (R_ij = R_i^T R_j).</field>
      <field type="float" name="vx" units="m/s">Relative velocity R_i^T (v_j - v_i), observer's body x; valid when flags bit 0 is set (else 0).</field>
      <field type="float" name="vy" units="m/s">Relative velocity, observer's body y.</field>
      <field type="float" name="vz" units="m/s">Relative velocity, observer's body z.</field>
      <field type="float" name="wx" units="rad/s">Relative angular velocity omega_ij = R_ij omega_j - omega_i in the observer's body frame, x; valid when flags bit 0 is set (else 0).</field>
      <field type="float" name="wy" units="rad/s">Relative angular velocity, y.</field>
      <field type="float" name="wz" units="rad/s">Relative angular velocity, z.</field>
      <field type="float" name="position_std" units="m">1-sigma noise of each position component, isotropic (0: exact).</field>
      <field type="float" name="attitude_std" units="rad">1-sigma noise of the attitude, a right rotation vector in the observed vehicle's body frame, each component (0: exact).</field>
      <field type="float" name="velocity_std" units="m/s">1-sigma noise of each relative velocity component (flags bit 0).</field>
      <field type="float" name="rate_std" units="rad/s">1-sigma noise of each relative angular velocity component (flags bit 0).</field>
      <field type="uint8_t" name="vehicle_id">Observer's 1-based vehicle id in the scenario.</field>
      <field type="uint8_t" name="observed_id">Observed vehicle's 1-based vehicle id in the scenario.</field>
      <field type="uint8_t" name="quality">Detection quality, 0-100 (the ideal sensor: 100); 0: unknown.</field>
      <field type="uint8_t" name="flags">Bit 0: the twist fields (vx..vz, wx..wz, velocity_std, rate_std) hold a measurement.</field>
    </message>
  </messages>
</mavlink>
