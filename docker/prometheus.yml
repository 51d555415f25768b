# Scrapes the compose services; in Kubernetes use the prometheus.io/* annotations on the
# graspd Service instead.
global:
  scrape_interval: 15s
scrape_configs:
  - job_name: graspd
    static_configs:
      - targets: ["graspd:9100"]
  # graspd-cuda runs only under the "cuda" profile. DNS discovery adds it while its name
  # resolves, where a static target would report a down server the rest of the time.
  - job_name: graspd-cuda
    dns_sd_configs:
      - names: ["graspd-cuda"]
        type: A
        port: 9100
