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
  overrun_budget: null    # overruns (command after the next tick's start) tolerated before a safe stop; null: no limit
  realtime_priority: 0    # SCHED_FIFO priority (1..99) if the OS grants it; 0 = normal scheduling
  slice_us: 100.0         # loop's EEVDF time slice (Linux >= 6.12, unprivileged): preempts a busy neighbour at once; 0 = kernel's
  cpu: null               # pin the loop to this CPU; auto: the one with the fewest device IRQs (real clock; the writer kept off it); null: not pinned
  sync_source: python     # python: the loop sends SYNC; kernel: SocketCAN's broadcast manager does (real clock only)
controller:
  gains: [940.51, 23.028] # K (V/rad, V s/rad) for u = -K e, from `rig gains` (poles -49.8 +- 40.8j /s)
  feedforward: true       # V_d of eq. 9
  feedback: true          # u = -K e of eq. 10
  feedforward_at: mid     # evaluate theta_d, its derivatives and V_d mid-hold (t_k + T/2) or at the sample
  friction_feedforward: false  # add c sign(dtheta_d)/b0 to V_d: the model's Coulomb friction (an identified plant.yaml's c)
  max_angle_error: 0.003      # rad   } Bryson weights of the LQR design in `rig gains`
  max_velocity_error: 0.3     # rad/s }
  max_feedback_voltage: 3.0   # V     }
sensing:
  scheme: foh             # zoh | foh | zoh+filter | foh+filter | edge | kalman, or a plugin's (docs/extending.md)
  # the own tunables of the schemes that declare them (edge, kalman, a plugin's: docs/extending.md);
  # their old keys sensing.edge_window, kalman_input_noise_v, kalman_disturbance_rate_v still load
  options:
    edge:
      window: 20.0           # least-squares fit over the crossings of the last 20 T (at least 3)
    kalman:
      input_noise_v: 0.1       # white input-voltage noise per sample (unmodelled torque)
      disturbance_rate_v: 1.0  # drift of the input-disturbance state, V/sqrt(s)
  # 2nd-order low-pass of the +filter schemes. It sits inside the feedback loop: every 100 Hz
  # less costs phase margin at the ~17 Hz gain crossover (unfiltered 46 deg; 200 Hz: 40, 50 Hz: 18,
  # 25 Hz: unstable). 200 Hz keeps the cost under 10 deg (`rig study`, docs/paper.md).
  filter_cutoff_hz: 200.0
  filter_damping: 0.7071  # Butterworth
  # angle: filter the sensed angle (the paper's Fig. 5); error: filter reference - angle, so the
  # filter's lag does not act on the known reference (at 50 Hz it lags the 2 Hz motion 0.057 rad,
  # a 5.7 % peak-to-peak error by construction). Loop dynamics are the same either way.
  filter_input: error
  foh_lead: 0.5           # FOH/edge/kalman estimate evaluated this fraction of T after the sample
  # Dirty-derivative velocity estimate. 40 Hz: phase margin 46 deg (20 Hz: 32, 10 Hz: 17); a count
  # step gives a K2*b0*count = 8 V feedback spike (12 V after the FOH's 1.5x extrapolation).
  velocity_cutoff_hz: 40.0
  # angle: differentiate the sensed angle; error: differentiate angle - reference and add the exact
  # reference velocity. Same count noise, same loop, but no K2*(w/wc)*w*A = 1.45 V of lag feedthrough.
  velocity_source: error
  encoder_quantiser: floor  # the encoder's count convention (edge, kalman); sim.yaml must agree
trajectory:
  amplitude: 0.1          # rad  } eq. 7: 0.1 sin(4 pi t)
  frequency: 2.0          # Hz   }
safety:
  voltage_limit: 10.0     # V: the rig never commands more (amplifier rail is 12 V)
  angle_limit: 0.5        # rad: abort and disable the amplifier past it
  # what the drive reports is checked too: it must be in "operation enabled" from its first status
  # on, its applied voltage must follow the command (the status sent at SYNC k reports tick k-1's
  # command; ticks with the drive's own limit active are excluded), and it must keep reporting
  applied_tolerance: 0.05       # V
  applied_mismatch_ticks: 10    # ticks in a row off by more than applied_tolerance before a safe stop
  drive_silent_ticks: 20        # ticks without any drive status before a safe stop
# Bring-up direction check (rig/control/direction.py; `rig probe --direction` runs it alone): with
# the pendulum still, an open-loop doublet (+amplitude for pulse, then -amplitude for pulse: it ends
# near rest) before the first control tick; the sign of the first excursion of excursion_counts
# within window of the pulse decides. Reversed: exit 1, "set encoder.direction: -1" (rig.yaml).
# No motion: exit 1, saying from the drive's applied-voltage report whether the drive did not
# apply the voltage or the encoder is not on this shaft. Without this section the check is off.
direction_check:
  enabled: true
  amplitude: 2.0          # V (at most safety.voltage_limit): 2 V for 40 ms turns Table 1's pendulum ~4 counts
  pulse: 0.04             # s, each half of the doublet
  max_motion: 0.1         # rad the check may move the pendulum (below safety.angle_limit): else exit 1
  excursion_counts: 3     # counts of the first excursion that decides its sign
  window: 0.1             # s after the pulse's start within which it must come
  still_time: 0.5         # s the count must stay within still_counts, before the pulse and after it
  still_counts: 1         # counts the reading may wander and be still (a floor quantiser at an edge toggles)
  settle_timeout: 10.0    # s to wait for still (before and after) before giving up, exit 1
identify:                 # the excitation of `rig identify` (docs/identify.md)
  band_hz: [0.2, 3.0]     # Hz: the chirp's sweep, prbs's fastest switching, steps' slowest hold; top <= Nyquist/2
  voltage_limit: null     # V: the excitation's peak command; null: safety.voltage_limit (never above it)
  angle_margin: 0.6       # the motion stays below this share of safety.angle_limit (less one encoder count)
  min_counts: 50          # the motion is large enough at this many counts (or half the window, if more)
  start_amplitude: 0.2    # V: the first trial's peak command, raised until the motion is large enough
