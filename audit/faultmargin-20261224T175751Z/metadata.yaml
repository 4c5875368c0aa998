rosbag2_bagfile_information:
  version: 4
  storage_identifier: mcap
  duration:
    nanoseconds: 1798135075869046088
  starting_time:
    nanoseconds_since_epoch: 0
  message_count: 105
  topics_with_message_count:
    - topic_metadata:
        name: /faultmargin/boundary_pressure
        type: sensor_msgs/msg/FluidPressure
        serialization_format: cdr
        offered_qos_profiles: ""
      message_count: 80
    - topic_metadata:
        name: /faultmargin/forecast
        type: faultmargin_msgs/msg/FailureForecast
        serialization_format: cdr
        offered_qos_profiles: ""
      message_count: 9
    - topic_metadata:
        name: /faultmargin/decision
        type: faultmargin_msgs/msg/Decision
        serialization_format: cdr
        offered_qos_profiles: ""
      message_count: 9
    - topic_metadata:
        name: /diagnostics
        type: diagnostic_msgs/msg/DiagnosticArray
        serialization_format: cdr
        offered_qos_profiles: ""
      message_count: 7
  compression_format: ""
  compression_mode: ""
  relative_file_paths:
    - faultmargin-20261224T175751Z_0000.mcap
    - faultmargin-20261224T175751Z_0001.mcap
