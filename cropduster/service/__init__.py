"""The planner service behind `cropduster fly`, by job: the run's options (`options`), the
clocks (`clocks`), the drone actor (`drone`), the pump watchdog (`watchdog`), the readings'
way to the controller (`feed`), the tick's ends on the team (`tick`), the record (`recorder`,
`figures`, `rundir`) and the lifecycle from connection to report (`lifecycle`: `fly`)."""
