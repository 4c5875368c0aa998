rosbag2_bagfile_information:
  version: 4
  storage_identifier: mcap
  duration:
    nanoseconds: 6100065884
  starting_time:
    nanoseconds_since_epoch: 1798135076872353150
  message_count: 8
  topics_with_message_count:
    - topic_metadata:
        name: /faultmargin/boundary_pressure
        type: sensor_msgs/msg/FluidPressure
        serialization_format: cdr
        offered_qos_profiles: ""
      message_count: 0
    - topic_metadata:
        name: /faultmargin/forecast
        type: faultmargin_msgs/msg/FailureForecast
        serialization_format: cdr
        offered_qos_profiles: ""
      message_count: 0
    - topic_metadata:
        name: /faultmargin/decision
        type: faultmargin_msgs/msg/Decision
        serialization_format: cdr
        offered_qos_profiles: ""
      message_count: 1
    - topic_metadata:
        name: /diagnostics
        type: diagnostic_msgs/msg/DiagnosticArray
        serialization_format: cdr
        offered_qos_profiles: ""
      message_count: 7
  compression_format: ""
  compression_mode: ""
  relative_file_paths:
    - faultmargin-20261224T175756Z-2_0000.mcap
