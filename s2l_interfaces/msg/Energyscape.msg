# Acoustic energy of an in-air sonar array over azimuth x range: the output of matched
# filtering, delay-and-sum beamforming and envelope detection for one emitted sweep.
#
# Layout of `image`: [azimuth][range], row-major. Element (a, r) is image[a * range_count + r],
# where azimuth index a stands for azimuth_min + a * (azimuth_max - azimuth_min) / (azimuth_count - 1)
# (counter-clockwise positive, REP-103, 0 = straight ahead along +x of header.frame_id) and range
# index r stands for the bin centre range_min + (r + 0.5) * (range_max - range_min) / range_count.
# len(image) == azimuth_count * range_count.

std_msgs/Header header          # stamp: emission time; frame_id: the sonar's frame (sonar_link)

# azimuth axis (radians), inclusive at both ends
float32 azimuth_min
float32 azimuth_max
uint32 azimuth_count

# range axis (metres): range_count bins of equal width over [range_min, range_max)
float32 range_min
float32 range_max
uint32 range_count

float32 speed_of_sound          # m/s used to turn time of flight into range
float32 frequency_min           # Hz, lower edge of the emitted band
float32 frequency_max           # Hz, upper edge of the emitted band

# Energy scale of `image`; consumers must check it before use.
string SCALE_LINEAR=linear      # energy relative to scale_reference (dimensionless)
string SCALE_DB=dB              # 10*log10(energy / scale_reference)
string energy_scale
float32 scale_reference         # the reference energy of the scale
float32 scale_floor             # lowest value the image holds (e.g. the dB floor it was clipped to)

float32[] image
