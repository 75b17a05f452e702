"""The executor's phases, each a small step over the robot interface that the executor
(:mod:`pipeline.execution.executor`) sequences: :mod:`.follow` (the plan follower every phase
runs on), :mod:`.contact` (the references and task frames in contact), :mod:`.grasp`,
:mod:`.unlatch`, :mod:`.probe` (the swing found by touch), :mod:`.swing` (with the release);
:mod:`.interrupts` the stops and retries they raise. Each function takes the executor, whose state (belief, commands, monitors) they share."""
