"""Emulated Dynamixel motors and rigs, so the whole real-robot stack runs without a robot.

Layers, lowest first: ``motor`` (one motor's control table and physics), ``wire`` (the
pseudo-terminal and the wire-time arithmetic), ``chain`` (a chain of motors answering
Protocol 2.0 on one pty, the way a U2D2 and its motors would), ``rig`` (a chain per arm of
a rig file, with a puppeteer moving the leaders). Lower modules import only
``hardware.dynamixel``; ``rig`` also uses the robot layer (``hardware.rig``,
``hardware.arm``).

What is emulated (the ROBOTIS e-manual: Protocol 2.0, https://emanual.robotis.com/docs/en/dxl/protocol2/, and the control tables, e.g. https://emanual.robotis.com/docs/en/dxl/x/xm430-w350/):

* A control table per model with its EEPROM defaults; reads of any register, writes that
  cover whole registers. Read-only registers and EEPROM writes with torque on are refused
  with the access error; a Goal_Position outside [Min_Position, Max_Position] in position
  mode gets the data limit error and is not applied.
* Torque and operating modes. In the position modes (3, 4, 5) the position follows the goal
  as a first-order lag with time constant ``time_constant_s`` in wall time; velocity mode
  integrates Goal_Velocity; current and PWM modes hold still. Present_Velocity is the
  lag's derivative; Present_Current (Present_Load on XL/XC models) is proportional to the
  position error, clipped to Current_Limit (and Goal_Current in mode 5). Turning torque on
  sets Goal_Position to the present position, so the motor does not jump.
* Hardware errors: :meth:`trigger_overload` sets the overload bit, turns torque off and
  puts the alert bit in every status packet; torque cannot be turned on again; only a
  REBOOT clears it. A reboot answers first, then resets RAM to defaults and stays silent
  for ``boot_s``.
* Secondary_ID: a motor whose Secondary_ID names another ID obeys instructions sent to that
  ID without answering (the shadow shoulder and elbow motors follow their masters).
* Bus_Watchdog (units of 20 ms): once armed, if no instruction for the motor arrives within
  the period, the motor stops: Goal_Position is frozen at the present position,
  Bus_Watchdog reads -1, and writes of Goal_* registers get the data range error until the
  host writes Bus_Watchdog = 0. Torque stays on. Any instruction that addresses the motor
  (its ID, its Secondary_ID, broadcast, or its ID in a sync list) counts as communication.
* Baud rate: a motor ignores packets when the host's port speed differs from its Baud_Rate
  (on a real bus it would see garbage), which is what a wrong ``--baud`` looks like.
* Faults on demand (:meth:`inject`): a dropped reply, a corrupt CRC, a late reply, a motor
  that stops answering.

Not emulated: Status_Return_Level (every instruction to one ID is answered), Drive_Mode,
profiles, Homing_Offset, gravity (a motor with torque off stays where it is; tests move it
with :meth:`set_position`). The wire time of every transaction is computed from the bytes
and the baud rate (:attr:`transactions`) but not waited out: a pty is faster than a bus.

"""
