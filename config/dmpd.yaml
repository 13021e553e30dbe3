# dmpd configuration. Every key is optional; the values below are the defaults.
# Units: metres, seconds, radians, robot base frame (except names ending in _ms).
# An unknown key or a bad value stops the daemon at start with a message naming the key.
zenoh:
  # prefix of every key (dmp/goal, dmp/play, ...); one per arm in a cell: cell1/arm1/dmp
  prefix: dmp
  # zenoh session mode of the daemon
  mode: peer
  # endpoints the daemon listens on
  listen: ['tcp/127.0.0.1:7447']
  # endpoints (routers, peers) the daemon connects to
  connect: []
  # multicast scouting; off so the robot PC does not chatter
  multicast_scouting: false
  # a zenoh JSON5 config merged underneath these settings (TLS, user/password, ACL)
  config_file: null
  # user/password authentication: the daemon's (and its generator's) user name; its password is its line in users_file (docs/cell.md)
  user: null
  # user/password authentication: file of user:password lines; who may connect to the daemon (its own user included: the generator connects as it)
  users_file: null
  # mutual TLS on tls/ endpoints: the cell's CA certificate (PEM) that signs every certificate
  tls_root_ca: null
  # mutual TLS: this daemon's certificate (PEM, signed by the CA)
  tls_certificate: null
  # mutual TLS: this daemon's private key (PEM; keep it 0600)
  tls_private_key: null
  # allow a listen endpoint beyond loopback without authentication (anyone on the network may then move the arm); warned at every start
  insecure: false
store:
  # motion library directory; empty: $STATE_DIRECTORY/motions under systemd, else ~/.local/state/dmpd/motions
  path: ''
robot:
  # sim: the simulated controller in-process; melfa: MXT over UDP (a real one or dmpd-melfa-sim)
  backend: sim
  # controller address (melfa backend)
  host: 127.0.0.1
  # controller UDP port (melfa backend)
  port: 10000
  # the controller's control cycle in s: 0.00711 (CR750/CR751, CR800-Q, CRn-500 with H7 software), 0.0035 (CR800-R/D); the generator locks onto the controller's own clock from its replies
  cycle: 0.00711
  # seconds without a reply that make a lost link (a blind stop follows); 14 cycles: a reply may come 2 cycles late, and a PC without real-time guarantees stalls for tens of milliseconds
  lost_after: 0.1
  # seconds a session start (and the reconnect of an ack) waits for the controller
  open_timeout: 1.0
  # Mxt filter time constant, ms: the one of the robot program's Mxt line (melfa), the simulator's; the arm model until one is identified (dmpctl arm identify, every motion)
  filter_ms: 10
  # time constant of the encoders behind the filtered command, s (the simulator's too): a guess until the arm is identified (dmpctl arm identify, every motion); 30 % off it is warned
  servo_lag: 0.02
  # how far the controller's reported positions may be from what the commands make of a healthy arm, m
  feedback_tolerance: 0.01
  # for how long beyond feedback_tolerance before it is a FAULT, s
  feedback_time: 0.1
  # first of 16 output bits carrying the controller's error number (docs/melfa.md); null: not read (melfa), the simulator's bits 900.. (sim; on a real MELFA 900-907 are the hand outputs)
  alarm_bit_top: null
  # sim backend: boundary: the simulated controller runs its own cycle and answers at its end, as a real one; immediate: one cycle per packet, answered at once (unit tests)
  sim_reply: boundary
  # sim backend, boundary: whole cycles the simulated controller answers later
  sim_reply_delay: 0
  # sim backend, boundary: the simulated controller's cycle is cycle * (1 + sim_drift)
  sim_drift: 0.0
  # sim backend: dmpctl ack is the in-process controller's reset (it has no operation panel): a latched alarm is cleared and its program started again, as an operator's RESET and start would
  sim_reset_on_ack: true
  # a plan keeps |J5| at least this far from the wrist singularity (J5 = 0), deg; 0: not checked
  singularity_margin_deg: 5.0
limits:
  # max Cartesian velocity per axis, m/s
  velocity: [0.25, 0.25, 0.25]
  # max acceleration per axis, m/s^2
  acceleration: [2.0, 2.0, 2.0]
  # max jerk per axis, m/s^3
  jerk: [20.0, 20.0, 20.0]
workspace:
  # lower corner of the workspace box, m (robot base frame)
  min: [0.28, -0.28, 0.12]
  # upper corner of the workspace box, m (robot base frame)
  max: [0.5, 0.28, 0.52]
generator:
  # SCHED_FIFO priority of the generator process; 0: do not ask
  priority: 50
  # CPU the generator is pinned to; null: no pinning
  cpu: null
  # dmp/state publication rate, Hz
  state_rate: 50.0
  # time constant of the goal filter, s
  goal_filter: 0.1
  # a_e of phase stopping, 1/m^2: the phase halves its speed at 1 cm tracking error
  phase_stop_gain: 10000.0
  # distance to the goal from which a direct jerk-limited move lands on it, m
  settle_tolerance: 0.0005
  # slow the DMP's own time (phase and transformation together) so that its path stays within the velocity/acceleration/jerk limits; false: phase stopping alone
  temporal_coupling: true
  # SETTLING lasting longer than this many taus (and at least this many seconds) ends the run with an error event and a smooth stop
  settle_timeout: 3.0
camera:
  # demo (the shipped recording), a recording directory, or live
  source: demo
  # live: left camera device index or path
  left: '0'
  # live: right camera device index or path; empty with side_by_side
  right: '1'
  # live: one device delivering left|right in one frame
  side_by_side: false
  # live: frame width per camera, px
  width: 640
  # live: frame height, px
  height: 480
  # stereo calibration YAML; null: the recording's calibration.yaml
  calibration: null
  # HSV lower threshold (OpenCV ranges); null: from the sample region
  hsv_lower: null
  # HSV upper threshold; hue below lower means it wraps around 0
  hsv_upper: null
  # x, y, w, h of the ball in the first left frame; null: the ball is found automatically
  sample_region: null
teach:
  # live recording length for a teach, s
  seconds: 6.0
  # live teach: seconds counted down (in events) before recording
  countdown: 3
  # where live teaches keep their recordings; empty: recordings/ beside the motion library
  recordings: ''
  # live recordings kept (the newest); older ones are deleted after a teach
  keep_recordings: 20
  # basis functions; null: chosen from the demonstration
  n_bases: null
  # spring constant of the transformation system (a motion's K is 1..1e4)
  K: 150.0
  # damping; null: 2 sqrt(K) (critically damped)
  D: null
  # basis centres equally spaced in time or in phase
  spacing: time
  # directories a teach or recognize may read recordings from (and below them); the shipped demo recording, camera.source and the live recordings next to the library are always allowed
  recording_roots: []
runs:
  # record every play (commands, replies, DMP state, events) as an MCAP file
  record: true
  # where the run records are kept; empty: runs/ beside the motion library
  path: ''
  # run records kept (the newest); older ones are deleted when a run ends
  keep: 100
