"""The simulated machine itself: parameters, the compiled plant and sensor models, one tick, the `simulate` API."""
