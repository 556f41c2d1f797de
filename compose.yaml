# walkweigh on a scale computer: a Zenoh router and the four services, one image.
# Each service is a peer that connects to the router by TCP (containers get no multicast).
# Serial devices: set WALKWEIGH_SCALE_DEVICE / WALKWEIGH_RFID_DEVICE (defaults /dev/ttyUSB0, /dev/ttyUSB1).
name: walkweigh

x-service: &service
  image: walkweigh:latest
  build: .
  restart: unless-stopped
  depends_on:
    - router
  volumes:
    - walkweigh-data:/data
    - ./walkweigh.toml:/etc/walkweigh.toml:ro
  environment:
    WALKWEIGH_CONFIG: /etc/walkweigh.toml
    WALKWEIGH_BUS_CONNECT: tcp/router:7447
    WALKWEIGH_BUS_LISTEN: tcp/0.0.0.0:0
    WALKWEIGH_STORE_DATA_DIR: /data

services:
  router:
    image: eclipse/zenoh:1.10.2
    restart: unless-stopped
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    ports:
      - "127.0.0.1:7447:7447"

  # Secured variant for farms linked across the internet: `docker compose --profile secure up`
  # runs this router instead of the plain one (stop the plain one first): mutual TLS on 7448 and
  # access control, from deploy/zenoh-router-tls.json5; put farm-ca.pem, router.pem and
  # router.key (made with your farm CA) in ./certs.
  router-secure:
    image: eclipse/zenoh:1.10.2
    profiles: ["secure"]
    restart: unless-stopped
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      - ./deploy/zenoh-router-tls.json5:/etc/zenoh/router.json5:ro
      - ./certs:/certs:ro
    ports:
      - "7448:7448"

  store:
    <<: *service
    command: ["store"]

  estimate:
    <<: *service
    command: ["estimate"]

  segment:
    <<: *service
    command: ["segment"]

  acquire:
    <<: *service
    command: ["acquire", "--source", "serial",
              "--scale", "/dev/scale", "--rfid", "/dev/rfid"]
    devices:
      - "${WALKWEIGH_SCALE_DEVICE:-/dev/ttyUSB0}:/dev/scale"
      - "${WALKWEIGH_RFID_DEVICE:-/dev/ttyUSB1}:/dev/rfid"

volumes:
  walkweigh-data:
