"""The forecast stage: what the controllers believe about the bodies around them.

:mod:`era.forecast.tracker` keeps a track of every intruder the event lists report, step to step
(association, a Kalman filter per track, coasting through missed detections, latency compensation),
and gives the controllers a filtered event list in the observation's own format.
"""
