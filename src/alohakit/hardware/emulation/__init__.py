"""Emulated Dynamixel motors and rigs, so the whole real-robot stack runs without a robot.

Layers, lowest first: ``motor`` (one motor's control table and physics), ``wire`` (the
pseudo-terminal and the wire-time arithmetic), ``chain`` (a chain of motors answering
Protocol 2.0 on one pty, the way a U2D2 and its motors would), ``rig`` (a chain per arm of
a rig file, with a puppeteer moving the leaders). Lower modules import only
``hardware.dynamixel``; ``rig`` also uses the robot layer (``hardware.rig``,
``hardware.arm``).

What is emulated (the ROBOTIS e-manual: Protocol 2.0, https://emanual.robotis.com/docs/en/dxl/protocol2/, and the control tables, e.g. https://emanual.robotis.com/docs/en/dxl/x/xm430-w350/):

* A control table per model with its factory values, and the registers each motor keeps
  (``stored``; the emulated rig's presets: ``"factory"`` for a replaced motor, ``"aloha"``
  for what hardware/stored_config.py expects); reads of any register, writes that cover
  whole registers. Read-only registers and EEPROM writes with torque on are refused with
  the access error; a Goal_Position outside [Min_Position, Max_Position] in position mode
  is not applied (a WRITE gets the data limit error; a SYNC_WRITE has no reply, so the goal
  is dropped without a word). Drive_Mode bit 0 reverses the direction and Homing_Offset
  shifts Present_Position. Status_Return_Level: 0 answers only PING, 1 also reads, 2 all.
* Timing: a reply reaches the host after the instruction's and the replies' wire time (10
  bits a byte at the baud rate), each answering motor's Return_Delay_Time (units of 2 us,
  factory 250) and the USB adapter's latency timer (``latency_timer_ms``: FTDI's default 16,
  ALOHA's udev rule 1), optionally published as a fake sysfs file the host may lower.
* Torque and operating modes. In the position modes (3, 4, 5) the position follows the goal
  as a first-order lag with time constant ``time_constant_s`` in wall time; velocity mode
  integrates Goal_Velocity; current and PWM modes hold still. Present_Velocity is the
  lag's derivative; Present_Current (Present_Load on XL/XC models) is proportional to the
  position error, clipped to Current_Limit (and Goal_Current in mode 5). Turning torque on
  keeps the last Goal_Position the motor was given (as the hardware does): a host that does
  not set the goal to the present position first sees the arm jump. With torque off a
  follower's shoulder and elbow fall toward the table (``gravity``, about 3 degrees per
  100 ms), so code that drops the arms shows it.
* Hardware errors: :meth:`trigger_overload` sets the overload bit, turns torque off and
  puts the alert bit in every status packet; torque cannot be turned on again; only a
  REBOOT clears it. A reboot answers first, then resets RAM to its power-on values and
  stays silent for ``boot_s``.
* Secondary_ID: a motor whose Secondary_ID names another ID obeys instructions sent to that
  ID without answering (the shadow shoulder and elbow motors follow their masters).
* Bus_Watchdog (units of 20 ms): once armed, if no instruction for the motor arrives within
  the period, the motor stops: Goal_Position is frozen at the present position,
  Bus_Watchdog reads -1, and writes of Goal_* registers get the data range error until the
  host writes Bus_Watchdog = 0. Torque stays on. Any instruction that addresses the motor
  (its ID, its Secondary_ID, broadcast, or its ID in a sync list) counts as communication.
* Baud rate: a motor ignores packets when the host's port speed differs from its Baud_Rate
  (on a real bus it would see garbage), which is what a wrong ``--baud`` looks like.
* Faults on demand (:meth:`inject`, emulation/faults.py): a dropped reply, a corrupt CRC, a
  late reply (after the host's timeout: it arrives while the host waits for the next
  reply), a motor that stops answering, a too-long reply, a reply cut short, and a stale
  reply (a reply to an abandoned request sitting in the host's input).

Not emulated: profiles, the leaders' own weight (a leader with torque off stays where it is;
tests and the puppeteer move it with :meth:`set_position`), collisions of replies.

"""
