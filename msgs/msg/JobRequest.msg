# A job for a sim node, sent by the orchestrator.

uint32 KIND_LOAD_CHECKPOINT=1
uint32 KIND_FORK_CHECKPOINT=2
uint32 KIND_SET_FRICTION=3
uint32 KIND_RUN_STAGE=4
uint32 KIND_WRITE_CHECKPOINT=5
uint32 KIND_PUBLISH_SNAPSHOT=6
uint32 KIND_SHUTDOWN=7
uint32 KIND_PREPARE=8
uint32 KIND_BIAXIAL=9
uint32 KIND_HOLD_POINT=10
uint32 KIND_PROBE=11

# Identifier of the job, unique within a campaign.
uint64 job_id
# What to do: one of the KIND_ constants.
uint32 kind
# The job's parameters, a UTF-8 JSON document (empty for none); at most 4096 bytes.
string spec
