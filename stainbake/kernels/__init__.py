"""Pure Warp code: ``@wp.func`` and ``@wp.kernel`` only, no Python state and no I/O."""
