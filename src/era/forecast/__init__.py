"""The forecast stage: what the controllers believe about the bodies around them, and what each
candidate command would meet.

:mod:`era.forecast.tracker` keeps a track of every intruder the event lists report, step to step
(association, a Kalman filter per track, coasting through missed detections, latency compensation),
and gives the controllers a filtered event list in the observation's own format.
:mod:`era.forecast.scene` says where the bodies are and how they move (from the world's truth or the
event list), :mod:`era.forecast.predict` predicts and scores candidates over a horizon,
:mod:`era.forecast.search` searches a fixed pattern of them, and :mod:`era.forecast.kernels` is the
compiled pass of the event list's forecast. One implementation serves the privileged oracle, the
deployable planner and ERA's verification; :mod:`era.forecast.config` holds their settings.
"""
