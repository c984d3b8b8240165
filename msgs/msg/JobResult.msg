# Final result of a job.

uint32 STATUS_OK=1
uint32 STATUS_FAILED=2
uint32 STATUS_REJECTED=3
uint32 STATUS_NOT_CONVERGED=4

# The job reported on.
uint64 job_id
# When, and at which step, the job ended.
dem_msgs/Header header
# Outcome: one of the STATUS_ constants.
uint32 status
# UTF-8 JSON result document, or the error text; at most 4096 bytes.
string detail
