"""Learning: the loss, the Optax/Orbax trainer, evaluation of sessions."""
