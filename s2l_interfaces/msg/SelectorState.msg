# State of the scan-source selector that feeds the SLAM node's /scan.

builtin_interfaces/Time stamp

string SOURCE_LIDAR=lidar
string SOURCE_PREDICTED=predicted
string SOURCE_FUSED=fused
string SOURCE_NONE=none          # nothing is published (both sources silent)
string source                    # the source in use now

# LiDAR quality figures, measured from the scan itself
float32 lidar_valid_fraction     # fraction of beams with a finite, in-range return
float32 lidar_clutter_fraction   # fraction of beams returning closer than the clutter range
float32 lidar_weak_fraction      # fraction of returns too weak for a surface at their range (fog)
float32 lidar_contradicted_fraction  # of the beams the prediction sees: LiDAR much nearer or silent
float32 lidar_disagreement       # mean |lidar - predicted| (m) over beams where both return; NaN if none
float32 lidar_quality            # combined quality in [0, 1]; 1 = trusted
bool lidar_degraded              # the policy does not trust the LiDAR now

bool smoke_detected              # the last smoke detector reading
bool lidar_alive                 # LiDAR published within the timeout
bool predicted_alive             # predictor published within the timeout

string reason                    # why the last switch happened
uint32 switches                  # number of source switches so far
float32 last_switch_delay        # s from the first degraded evidence to the switch
uint32 degraded_lidar_scans_published  # LiDAR scans below degrade_below that reached /scan (only the lidar mode lets any through)
