# Progress report of a running job.

# The job reported on.
uint64 job_id
# When, and at which step, the report was made.
dem_msgs/Header header
# Fraction of the job done, 0..1.
float64 fraction
# Engine steps taken by the job so far.
uint64 steps_done
# Human-readable progress note; at most 128 bytes of UTF-8.
string message
