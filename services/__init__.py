"""One package per process of the TMP loop; domain logic here never imports zenoh."""
