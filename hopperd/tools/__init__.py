"""Operator and developer tools around the daemon (selftest, its subprocess harness, replay server, service installer); nothing in the running daemon imports them."""
