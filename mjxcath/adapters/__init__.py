"""Adapters of the navigation env to other RL interfaces, each behind its own optional extra (imported only
when used): ``mjxcath.adapters.gymnasium`` (``gymnasium.Env`` and ``gymnasium.vector.VectorEnv``) and
``mjxcath.adapters.playground`` (MuJoCo Playground's ``MjxEnv``, for its wrappers and brax's trainers)."""
