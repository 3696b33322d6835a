"""The simulated world: sphere physics, spawners, scenarios, events, perception, the episode loop and the
Gymnasium environment (registered by ``import era``)."""
