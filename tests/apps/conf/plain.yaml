defaults:
  - override hydra/launcher: population
  - _self_

x: 1

hydra:
  callbacks:
    events:
      _target_: tests.apps.plain.EventLog
