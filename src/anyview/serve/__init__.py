"""`anyview serve`: a trained policy behind a websocket, one session per connected robot.

Modules, one idea each: :mod:`.protocol` (the wire format: msgpack with numpy arrays),
:mod:`.validation` (every client message checked into a typed request, or one error naming
the problem), :mod:`.session` (the policy loaded once; a session's own history, queue, random
stream and calibration) and :mod:`.server` (the websocket server: auth, limits, dispatch).
Importing this package loads neither torch nor websockets: the robot's client needs
:mod:`.protocol` only.
"""
