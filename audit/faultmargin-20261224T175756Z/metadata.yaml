rosbag2_bagfile_information:
  version: 4
  storage_identifier: mcap
  duration:
    nanoseconds: 0
  starting_time:
    nanoseconds_since_epoch: 1798135076362414893
  message_count: 1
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
      message_count: 0
    - topic_metadata:
        name: /diagnostics
        type: diagnostic_msgs/msg/DiagnosticArray
        serialization_format: cdr
        offered_qos_profiles: ""
      message_count: 1
  compression_format: ""
  compression_mode: ""
  relative_file_paths:
    - faultmargin-20261224T175756Z_0000.mcap
