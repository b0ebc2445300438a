<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS participant profile for ahpf_nav_ros processes on one machine.

  Use: export FASTRTPS_DEFAULT_PROFILES_FILE=<this file> (Fast DDS 2.x; FASTDDS_... in 3.x)
  together with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST.

  Why: a participant announces itself 5 times at 100 ms, then every 3 s. When two
  processes start close together, the first announcements are sometimes missed and
  matching then waits for the 3 s announcement (measured here: about 1 start in 5 took
  3.0 s instead of < 0.2 s). Twenty initial announcements cover a 2 s start-up window;
  with this file 20 of 20 trial starts matched in < 0.2 s. Nothing else is changed.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="ahpf_nav_ros_participant" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <initialAnnouncements>
            <count>20</count>
            <period><sec>0</sec><nanosec>100000000</nanosec></period>
          </initialAnnouncements>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
</profiles>
