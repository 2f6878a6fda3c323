# The control session: loop timing, controller, sensing, reference (eq. 7) and safety limits.
loop:
  period: 0.001           # s: 1 kHz, as in the paper
  duration: 10.0          # s of control per run
  clock: real             # real: wall-clock 1 kHz | sim: lockstep, each SYNC advances exactly one period
  encoder_timeout: 0.0006 # s after SYNC to wait for the encoder sample (real clock)
  lockstep_timeout: 2.0   # s of wall time to wait for the answer in lockstep before calling it lost
  startup_timeout: 2.0    # s to wait for both nodes' boot-up after the NMT reset that starts a run
  max_missed_in_row: 10   # encoder samples missing in a row before a safe stop
  settle_time: 2.0        # s excluded from the steady-state window
  spin_us: 200.0          # last part of each wait spent spinning instead of sleeping
controller:
  gains: [940.51, 23.028] # K (V/rad, V s/rad) for u = -K e, from `rig gains` (poles -49.8 +- 40.8j /s)
  feedforward: true       # V_d of eq. 9
  feedback: true          # u = -K e of eq. 10
  feedforward_at: mid     # evaluate theta_d, its derivatives and V_d mid-hold (t_k + T/2) or at the sample
  max_angle_error: 0.003      # rad   } Bryson weights of the LQR design in `rig gains`
  max_velocity_error: 0.3     # rad/s }
  max_feedback_voltage: 3.0   # V     }
sensing:
  scheme: foh             # zoh | foh | zoh+filter | foh+filter
  filter_cutoff_hz: 50.0  # 2nd-order low-pass of the +filter schemes
  filter_damping: 0.7071  # Butterworth
  foh_lead: 0.5           # FOH extrapolation evaluated this fraction of T after the sample
  velocity_cutoff_hz: 40.0  # dirty-derivative velocity estimate for the state feedback
trajectory:
  amplitude: 0.1          # rad  } eq. 7: 0.1 sin(4 pi t)
  frequency: 2.0          # Hz   }
safety:
  voltage_limit: 10.0     # V: the rig never commands more (amplifier rail is 12 V)
  angle_limit: 0.5        # rad: abort and disable the amplifier past it
