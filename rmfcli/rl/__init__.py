"""Learning: configuration, model factory, callbacks, policy files, training runs."""
